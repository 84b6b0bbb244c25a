#!/usr/bin/env bash
# Everything that checks the project: ruff, mypy, pytest (unit + hypothesis, the docstring
# examples, the slow and distributed tests, the built site in headless Chromium; the CUDA ones
# skip without a GPU), mkdocs --strict.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv dev,docs,nuscenes,lightning
source scripts/_docs_assets.sh  # the site's own MathJax (formulas without a network)
source scripts/_browser.sh      # Chromium for the site test

echo "== ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .

echo "== mypy (src/)"
.venv/bin/python -m mypy

run_pytest() {
  # pytest's exit code 5 means it collected no tests: that is a failure too
  set +e
  "$@"
  local status=$?
  set -e
  if [ "$status" -eq 5 ]; then
    echo "pytest collected no tests: that is a failure" >&2
    exit 1
  fi
  if [ "$status" -ne 0 ]; then
    exit "$status"
  fi
}

echo "== pytest (numpy 1.26, with nuscenes-devkit)"
run_pytest .venv/bin/python -m pytest "$@"
echo "== docstring examples (numpy 1.26)"
run_pytest .venv/bin/python -m pytest -q -p no:cacheprovider --doctest-modules src/longtail_contrast

# nuscenes-devkit pins numpy<2; the library itself must also work on numpy 2.x
echo "== pytest (numpy 2, without nuscenes-devkit)"
source scripts/_env.sh .venv-numpy2 dev
.venv-numpy2/bin/python -c "import numpy, sys; sys.exit(numpy.__version__ < '2')" || {
  echo ".venv-numpy2 does not have numpy 2" >&2
  exit 1
}
run_pytest .venv-numpy2/bin/python -m pytest -q -p no:cacheprovider "$@"

echo "== mkdocs build --strict"
export NO_MKDOCS_2_WARNING=1  # mkdocs-material end-of-life banner
site_dir=$(mktemp -d)
log_file=$(mktemp)
trap 'rm -rf "$site_dir" "$log_file"' EXIT
# mkdocs can exit 0 although strict mode found problems: check its log as well.
.venv/bin/mkdocs build --strict --site-dir "$site_dir" 2>&1 | tee "$log_file"
if grep -Eq "^(WARNING|ERROR)|Aborted with" "$log_file"; then
  echo "mkdocs reported warnings or errors" >&2
  exit 1
fi
echo "all checks passed"
