#!/usr/bin/env bash
# Run MISC on a throw-away multi-host network of network namespaces (needs root, iproute2, openssl).
#   sudo deploy/multihost.sh [--map paper] [--robots 3] [--security none|mtls|userpass] [--cut r1@20:5] ...
# See deploy/multihost.py --help.  Exit 77: namespaces cannot be made here.
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v uv >/dev/null 2>&1; then
    exec uv run python deploy/multihost.py "$@"
fi
exec python3 deploy/multihost.py "$@"
