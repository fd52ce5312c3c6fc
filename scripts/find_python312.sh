#!/usr/bin/env bash
# Prints the path of a Python 3.12 interpreter: the ROS 2 Jazzy wheels on PyPI are cp312 only,
# and Ubuntu 24.04 (Jazzy's platform) ships 3.12 as python3.
set -u
is312() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' >/dev/null 2>&1; }
for candidate in "${PYTHON312:-}" python3.12 python3; do
  [ -n "$candidate" ] || continue
  path=$(command -v "$candidate" 2>/dev/null) || continue
  if is312 "$path"; then echo "$path"; exit 0; fi
done
for path in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
  if [ -x "$path" ] && is312 "$path"; then echo "$path"; exit 0; fi
done
echo "mfpm_ros needs Python 3.12 (the ROS 2 Jazzy wheels are built for it) and none was found:" \
     "install python3.12 (Ubuntu 24.04: apt install python3.12-venv; elsewhere: pyenv install 3.12)" \
     "or set PYTHON312=/path/to/python3.12." >&2
exit 1
