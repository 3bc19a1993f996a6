#!/usr/bin/env bash
# System libraries the Python packages need but do not ship, installed only when missing:
#   libusb-1.0-0   `import open3d` fails without it
#   libegl1, libgl1-mesa-dri, libgles2   headless MuJoCo rendering (MUJOCO_GL=egl on software Mesa)
#   chromium   the operator console's browser tests (Playwright drives Debian's build; it downloads none)
set -euo pipefail
missing=()
have() { ldconfig -p | grep -q "$1"; }
have libusb-1.0.so.0 || missing+=(libusb-1.0-0)
have libEGL.so.1 || missing+=(libegl1)
have libGLESv2.so.2 || missing+=(libgles2)
ls /usr/lib/*/dri/swrast_dri.so /usr/lib/*/dri/*_dri.so >/dev/null 2>&1 || missing+=(libgl1-mesa-dri)
command -v openssl >/dev/null || missing+=(openssl)   # deploy/make-certs.sh: the CA and the principals' certificates (make up, its test)
command -v chromium >/dev/null || missing+=(chromium)   # tests/console: the page in a real browser
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing system packages: ${missing[*]}"
if [ "$(id -u)" -eq 0 ]; then sudo=""; elif command -v sudo >/dev/null; then sudo="sudo"; else
  echo "need root to install: apt-get install -y ${missing[*]}" >&2; exit 1; fi
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}" >/dev/null
