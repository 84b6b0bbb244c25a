# Sourced by the other scripts: create (once) and update the project's virtual environment.
# Usage: source scripts/_env.sh VENV_DIR EXTRAS
# torch==2.13.0 is installed first so that pip takes the CPU build and never a multi-GB CUDA one.
venv_dir=$1
extras=$2
python_bin=${PYTHON:-python3}
if [ ! -x "$venv_dir/bin/python" ]; then
  "$python_bin" -m venv "$venv_dir"
fi
stamp="$venv_dir/.stamp-$(cat pyproject.toml scripts/_env.sh | sha256sum | cut -c1-16)-${extras//,/-}"
if [ ! -f "$stamp" ]; then
  "$venv_dir/bin/python" -m pip install --quiet --upgrade pip
  "$venv_dir/bin/python" -m pip install --quiet torch==2.13.0
  "$venv_dir/bin/python" -m pip install --quiet -e ".[$extras]"
  rm -f "$venv_dir"/.stamp-*
  touch "$stamp"
fi
