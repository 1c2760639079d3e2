#!/bin/sh
# Install the Debian packages named as arguments, but only those missing.
# Needs root (or sudo) and apt-get; on other systems it says what to install and goes on.
set -u
missing=""
for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
[ -z "$missing" ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
    echo "lawine: please install these system packages (OpenMP for threads, OpenGL/EGL for rendering):$missing" >&2
    exit 0
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"
echo "lawine: installing system packages:$missing" >&2
$SUDO apt-get update -qq >/dev/null 2>&1 || true
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null || {
    echo "lawine: could not install:$missing (rendering tests will fail without them)" >&2
    exit 1
}
