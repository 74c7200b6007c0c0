#!/usr/bin/env bash
# Make the user/password dictionary of a MISC deployment (for router-userpass-acl.json5).
#
#   deploy/make-credentials.sh [-o FILE] [ROBOT_ID ...]      (default robots: 1 2 3)
#
# Writes FILE (default ./credentials.txt, mode 0600), one "user:password" per line, random passwords:
#   robot-<id>   for each robot,   world, store, ctl
# An existing FILE is kept: only users missing from it are added (so re-running adds robots).
# Give each host only its own line: deploy/render-config.py robot-userpass ... --credentials FILE
set -euo pipefail
out=./credentials.txt
while getopts "o:h" opt; do
    case "$opt" in
        o) out=$OPTARG ;;
        h) sed -n '2,10p' "$0"; exit 0 ;;
        *) sed -n '2,10p' "$0" >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
robots=("$@")
[ ${#robots[@]} -eq 0 ] && robots=(1 2 3)
command -v openssl >/dev/null 2>&1 || { echo "make-credentials.sh: openssl not found (apt-get install -y openssl)" >&2; exit 1; }
umask 077
touch "$out"
users=()
for id in "${robots[@]}"; do
    [[ "$id" =~ ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$ ]] || { echo "make-credentials.sh: bad robot id '$id'" >&2; exit 2; }
    users+=("robot-$id")
done
users+=(world store ctl)
for u in "${users[@]}"; do
    grep -q "^$u:" "$out" || echo "$u:$(openssl rand -hex 16)" >>"$out"
done
chmod 0600 "$out"
echo "make-credentials.sh: $out holds ${users[*]}" >&2
