# Sourced by test.sh: the headless browser of the site test (tests/docs/test_site.py), Debian's
# Chromium (Playwright drives it; its own browser download does not work offline).
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" -eq 0 ]; then
    apt-get install -y -qq chromium >/dev/null 2>&1 || {
      apt-get update -qq >/dev/null && apt-get install -y -qq chromium >/dev/null
    }
  else
    sudo apt-get install -y -qq chromium >/dev/null
  fi
fi
