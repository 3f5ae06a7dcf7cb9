#!/bin/bash
# Container health check without curl: one HTTP/1.1 GET over bash's /dev/tcp, exit 0 only
# on a 200 status line. The image's HEALTHCHECK runs it; compose uses the same command.
#
#   healthcheck.sh [PATH]     PATH defaults to /readyz (bundle open, model loaded)
#
# The port (and host) come from FACESYNTH_ADDR, the variable `facesynth serve` listens on
# (default 0.0.0.0:8080 in the image); a wildcard address is reached on loopback.
set -u

path=${1:-/readyz}
addr=${FACESYNTH_ADDR:-0.0.0.0:8080}
port=${addr##*:}
host=${addr%:*}
host=${host#[}
host=${host%]}
case $host in
    '' | 0.0.0.0 | '*') host=127.0.0.1 ;;
    ::) host=::1 ;;
esac
case $port in
    '' | *[!0-9]*)
        echo "healthcheck: cannot read a port from FACESYNTH_ADDR=$addr" >&2
        exit 2
        ;;
esac

# Connection refused or reset → unhealthy. Docker's --timeout bounds a connect that hangs.
exec 3<>"/dev/tcp/$host/$port" || exit 1
printf 'GET %s HTTP/1.1\r\nHost: %s:%s\r\nUser-Agent: facesynth-healthcheck\r\nAccept: */*\r\nConnection: close\r\n\r\n' \
    "$path" "$host" "$port" >&3 || exit 1
status_line=
IFS= read -r -t 3 status_line <&3 || [ -n "$status_line" ] || exit 1
exec 3<&- 3>&-
status_line=${status_line%$'\r'}
read -r _proto status _ <<<"$status_line"
if [ "${status:-}" = 200 ]; then
    exit 0
fi
echo "healthcheck: GET $path -> ${status_line:-no status line}" >&2
exit 1
