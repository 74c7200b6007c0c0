#!/usr/bin/env bash
# Make a TEST certificate authority and the certificates of a MISC deployment (openssl 1.1+ / 3.x).
#
#   deploy/make-certs.sh [-o DIR] [-s SAN]... [-d DAYS] [ROBOT_ID ...]
#   deploy/make-certs.sh [-o DIR] [-d DAYS] --add-robot ROBOT_ID...
#
#   --add-robot (or -a)  issue only robot-<id>.pem/.key for each ROBOT_ID, signed by the CA already in
#            DIR (ca.pem and ca.key, from an earlier run); nothing else in DIR changes, so the other
#            certificates stay valid and need no redistribution.  Refuses to overwrite an existing
#            robot-<id>.pem (remove it first to re-issue).
#   -o DIR   output directory (default ./certs); created; existing files are overwritten
#   -s SAN   extra subjectAltName of the router certificate, e.g. -s IP:192.168.1.10 -s DNS:store.lan
#            (127.0.0.1, ::1 and localhost are always included).  Every address or name the robots
#            use in their connect endpoint must be listed, or TLS verification fails.
#   -d DAYS  validity (default 825)
#   ROBOT_ID robot ids (default: 1 2 3); each gets robot-<id>.pem/.key with common name <id>
#
# Writes (PEM; keys are PKCS#8 EC P-256, mode 0600):
#   ca.pem ca.key            the test CA (keep ca.key off the robots)
#   router.pem router.key    server certificate of the router (the misc-mapstore host), CN "router"
#   robot-<id>.pem/.key      client certificate of robot <id>, CN "<id>"  (the ACL subject)
#   world.pem/.key           client certificate of misc-world, CN "world"
#   store.pem/.key           client certificate of misc-mapstore when it connects to a separate router, CN "store"
#   ctl.pem/.key             client certificate of misc-ctl (operator), CN "ctl"
#
# This is for test deployments: for production use your own CA and keep its key offline.
set -euo pipefail

out=./certs
days=825
sans=("IP:127.0.0.1" "IP:::1" "DNS:localhost")
add=0
usage() { sed -n '2,28p' "$0"; }
args=()
for a in "$@"; do
    case "$a" in
        --add-robot) args+=(-a) ;;
        --help) args+=(-h) ;;
        *) args+=("$a") ;;
    esac
done
set -- ${args[@]+"${args[@]}"}
while getopts "o:s:d:ah" opt; do
    case "$opt" in
        o) out=$OPTARG ;;
        s) sans+=("$OPTARG") ;;
        d) days=$OPTARG ;;
        a) add=1 ;;
        h) usage; exit 0 ;;
        *) usage >&2; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
robots=("$@")
if [ ${#robots[@]} -eq 0 ]; then
    [ "$add" = 1 ] && { echo "make-certs.sh: --add-robot needs at least one robot id" >&2; exit 2; }
    robots=(1 2 3)
fi

command -v openssl >/dev/null 2>&1 || { echo "make-certs.sh: openssl not found (apt-get install -y openssl)" >&2; exit 1; }
for id in "${robots[@]}"; do
    [[ "$id" =~ ^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$ ]] || { echo "make-certs.sh: bad robot id '$id'" >&2; exit 2; }
done

if [ "$add" = 1 ]; then
    for f in ca.pem ca.key; do
        [ -r "$out/$f" ] || { echo "make-certs.sh: --add-robot needs the existing CA: $out/$f not found or not readable (give -o DIR of the first run)" >&2; exit 2; }
    done
    for id in "${robots[@]}"; do
        [ -e "$out/robot-$id.pem" ] && { echo "make-certs.sh: $out/robot-$id.pem exists (remove it to re-issue robot $id)" >&2; exit 2; }
    done
fi

mkdir -p "$out"
umask 077
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# issue NAME CN USAGE [SAN]
issue() {
    local name=$1 cn=$2 usage=$3 san=${4:-}
    key "$out/$name.key"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        echo "extendedKeyUsage=$usage"
        echo "subjectKeyIdentifier=hash"
        echo "authorityKeyIdentifier=keyid,issuer"
        [ -n "$san" ] && echo "subjectAltName=$san"
    } >"$tmp/$name.ext"
    openssl req -new -key "$out/$name.key" -subj "/O=MISC test deployment/CN=$cn" -out "$tmp/$name.csr"
    openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
        -CAserial "$tmp/ca.srl" -days "$days" -sha256 -extfile "$tmp/$name.ext" -out "$out/$name.pem" 2>/dev/null
    chmod 0644 "$out/$name.pem"
    chmod 0600 "$out/$name.key"
}

issue_robot() {
    # A SAN is not needed for a client, but some verifiers want one: give a DNS name robot-<id>.
    issue "robot-$1" "$1" clientAuth "DNS:robot-$1"
}

if [ "$add" = 1 ]; then
    for id in "${robots[@]}"; do
        issue_robot "$id"
        openssl verify -CAfile "$out/ca.pem" "$out/robot-$id.pem" >/dev/null
    done
    echo "make-certs.sh: issued robots ${robots[*]} from the existing CA in $out (robot-<id>.pem/.key)" >&2
    exit 0
fi

# --- CA
key "$out/ca.key"
cat >"$tmp/ca.ext" <<EOF
basicConstraints=critical,CA:TRUE,pathlen:0
keyUsage=critical,keyCertSign,cRLSign
subjectKeyIdentifier=hash
EOF
openssl req -new -key "$out/ca.key" -subj "/O=MISC test deployment/CN=MISC test CA" -out "$tmp/ca.csr"
openssl x509 -req -in "$tmp/ca.csr" -signkey "$out/ca.key" -days "$days" -sha256 \
    -extfile "$tmp/ca.ext" -out "$out/ca.pem" 2>/dev/null

san_list=$(IFS=,; echo "${sans[*]}")
# The router also acts as a TLS client when it connects to another router, hence clientAuth too.
issue router router "serverAuth,clientAuth" "$san_list"
for id in "${robots[@]}"; do
    issue_robot "$id"
done
issue world world clientAuth "DNS:world"
issue store store clientAuth "DNS:store"
issue ctl ctl clientAuth "DNS:ctl"

chmod 0644 "$out"/*.pem
chmod 0600 "$out"/*.key
echo "make-certs.sh: wrote CA, router (SAN $san_list), robots ${robots[*]}, world, store, ctl to $out" >&2
