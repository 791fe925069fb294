#!/usr/bin/env bash
# Build and install the trendid_interfaces package into a venv holding the ROS 2 Jazzy PyPI
# wheels (make's step after the venv install): usage build_into_venv.sh VENV.
# In a ROS workspace build it with colcon instead (README).
set -euo pipefail
venv=$(cd "$1" && pwd)
py=$venv/bin/python
src=$(cd "$(dirname "$0")/trendid_interfaces" && pwd)
build=$venv/build/trendid_interfaces

# The wheels' exported cmake targets name the Python and numpy headers of the container they
# were built in (/opt/python/cp311-cp311/...): point them at this venv's interpreter.
inc=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
site=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
{ grep -rlZ --include='*Export.cmake' '/opt/python/cp3' "$venv/share" || true; } |
  xargs -0 -r sed -i -E \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#$inc#g" \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages#$site#g"

export AMENT_PREFIX_PATH=$venv CMAKE_PREFIX_PATH=$venv PATH=$venv/bin:$PATH
log=$venv/build/trendid_interfaces.log
mkdir -p "$venv/build"
if ! {
  cmake -S "$src" -B "$build" -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$py" \
    -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release &&
    cmake --build "$build" -j "$(nproc)" -- --no-print-directory &&
    cmake --install "$build"
} > "$log" 2>&1; then
  tail -n 40 "$log" >&2
  echo "build_into_venv.sh: building $src into $venv failed; full log: $log" >&2
  exit 1
fi
