#!/usr/bin/env bash
# Everything that checks the project: ruff, pytest (unit + hypothesis), mkdocs build --strict.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv dev,docs,nuscenes

echo "== ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .

echo "== pytest"
set +e
.venv/bin/python -m pytest "$@"
status=$?
set -e
if [ "$status" -eq 5 ]; then
  echo "pytest collected no tests: that is a failure" >&2
  exit 1
fi
if [ "$status" -ne 0 ]; then
  exit "$status"
fi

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
