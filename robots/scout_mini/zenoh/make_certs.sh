#!/usr/bin/env bash
# Certificates for the SCOUT Mini's secured Zenoh link (docs/security.md), made with openssl:
# one CA, the two routers' certificates (robot, workstation) and one client certificate per
# process, whose common name (CN) is what the robot router's access control matches.
#
#   robots/scout_mini/zenoh/make_certs.sh [OUT_DIR]        # default: certs/ beside this script
#   ROBOT_HOST=scout-01.lan WORKSTATION_HOST=ws-7.lan DAYS=365 robots/scout_mini/zenoh/make_certs.sh
#
# Re-running keeps the CA and every certificate already there and issues the missing ones, so a
# new process identity can be added without re-keying the robot. The CA's private key (ca.key)
# signs new identities: keep it on the workstation that issues them, never on the robot.
set -euo pipefail

out=${1:-"$(cd "$(dirname "$0")" && pwd)/certs"}
robot_host=${ROBOT_HOST:-scout-robot.local}
workstation_host=${WORKSTATION_HOST:-scout-workstation.local}
days=${DAYS:-365}
# CN = the process's node name (the launcher's is "launcher"); the routers carry their host names.
clients=${CLIENTS:-"launcher base controller policy operator"}

mkdir -p "$out"
umask 077
cd "$out"

if [[ ! -f ca.pem ]]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout ca.key -out ca.pem -days "$days" -subj "/CN=scout-dock-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

issue() {  # NAME CN SUBJECT_ALT_NAMES
  local name=$1 cn=$2 san=$3
  [[ -f "$name.pem" && -f "$name.key" ]] && return 0
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$name.key" -out "$name.csr" -subj "/CN=$cn" 2>/dev/null
  printf '%s\n' "subjectAltName=$san" "extendedKeyUsage=serverAuth,clientAuth" \
    "basicConstraints=critical,CA:FALSE" "keyUsage=critical,digitalSignature" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
    -out "$name.pem" -days "$days" -extfile "$name.ext" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
}

# Routers: the names a peer connects to (TLS checks them), loopback for the processes beside them.
local_names="DNS:localhost,IP:127.0.0.1,IP:::1"
issue robot-router robot-router "DNS:$robot_host,$local_names"
issue workstation-router workstation-router "DNS:$workstation_host,$local_names"
for client in $clients; do
  issue "$client" "$client" "$local_names"
done
chmod 644 ./*.pem
echo "certificates in $out: ca.pem robot-router workstation-router $clients"
