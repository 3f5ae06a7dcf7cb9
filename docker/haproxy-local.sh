#!/usr/bin/env bash
# docker/haproxy.cfg for a test on loopback, on stdout: its DNS server template replaced by
# static servers s1, s2, … on 127.0.0.1, and its binds moved to loopback ports.
#
#   bash docker/haproxy-local.sh LB_PORT STATS_PORT BACKEND_PORT... >haproxy.cfg
#
# Used by docker/check.sh (the load balancer's behaviour) and docker/rollout.sh.
set -euo pipefail
[ "$#" -ge 3 ] || { echo "usage: $0 LB_PORT STATS_PORT BACKEND_PORT..." >&2; exit 2; }
lb=$1 stats=$2
shift 2
servers="" n=0
for port in "$@"; do
    n=$((n + 1))
    servers="$servers\n    server s$n 127.0.0.1:$port"
done
sed -e "s/^    server-template facesynth 10 facesynth:8080/${servers#\\n}/" \
    -e 's/ resolvers docker init-addr none//' -e '/^resolvers docker/,/^$/d' \
    -e "s/^    bind :8080/    bind 127.0.0.1:$lb/" -e "s/^    bind :8404/    bind 127.0.0.1:$stats/" \
    "$(dirname "$0")/haproxy.cfg"
