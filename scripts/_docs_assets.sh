# Sourced by test.sh (and run before `mkdocs serve`): the site's own copy of MathJax, so that the
# formulas render without a network. It is fetched once from the npm registry into .cache/ and
# copied into docs/javascripts/mathjax/ (both ignored by git): the TeX-to-CHTML bundle, its TeX
# extensions (loaded on demand) and its fonts.
mathjax_version=3.2.2
mathjax_cache=".cache/mathjax-$mathjax_version"
if [ ! -f "$mathjax_cache/node_modules/mathjax/es5/tex-mml-chtml.js" ]; then
  mkdir -p "$mathjax_cache"
  npm install --prefix "$mathjax_cache" --no-audit --no-fund --no-save --silent \
    "mathjax@$mathjax_version" >/dev/null
fi
mathjax_source="$mathjax_cache/node_modules/mathjax/es5"
mathjax_site=docs/javascripts/mathjax
if [ ! -f "$mathjax_site/tex-mml-chtml.js" ]; then
  mkdir -p "$mathjax_site/input/tex" "$mathjax_site/output/chtml/fonts"
  cp "$mathjax_source/tex-mml-chtml.js" "$mathjax_site/"
  cp -r "$mathjax_source/input/tex/extensions" "$mathjax_site/input/tex/"
  cp -r "$mathjax_source/output/chtml/fonts/woff-v2" "$mathjax_site/output/chtml/fonts/"
fi
