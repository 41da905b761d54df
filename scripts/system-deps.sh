#!/usr/bin/env bash
# Ensure the Debian packages pegboard needs at run time: Mesa EGL for offscreen MuJoCo rendering and
# Graphviz for `pegboard bt --png`.
# Installs only what is missing; a machine without apt just gets a warning.
set -u
missing=""
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri graphviz; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
if [ -z "$missing" ]; then exit 0; fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "warning: missing$missing and no apt-get; offscreen rendering will not work" >&2; exit 0
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "installing$missing"
$SUDO apt-get update -qq && $SUDO apt-get install -y -qq $missing || echo "warning: could not install$missing" >&2
