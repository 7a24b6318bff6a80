#!/usr/bin/env bash
# A real S3-compatible server on loopback for the tests of the remote cache:
# moto's server (PyPI moto[server]: the S3 REST API, conditional writes
# included), with one bucket, styledem-test.
#   tests/tools/s3.sh start DIR   starts it (idempotent); prints the
#                                 endpoint URL to export as
#                                 STYLEDEM_TEST_S3_ENDPOINT
#   tests/tools/s3.sh stop DIR    stops what start started
set -euo pipefail
cmd=${1:?start or stop}
dir=$(realpath -m "${2:?a state directory}")
port=16819
endpoint=http://127.0.0.1:$port

if [ "$cmd" = stop ]; then
  if [ -f "$dir/moto.pid" ]; then
    pid=$(cat "$dir/moto.pid")
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 1 50); do
      kill -0 "$pid" 2>/dev/null || break
      sleep 0.1
    done
    rm -f "$dir/moto.pid"
  fi
  exit 0
fi

mkdir -p "$dir"
if [ ! -f "$dir/moto.pid" ] || ! kill -0 "$(cat "$dir/moto.pid")" 2>/dev/null; then
  # setsid: the server outlives this script, in a session of its own.
  setsid moto_server -H 127.0.0.1 -p "$port" >"$dir/moto.log" 2>&1 </dev/null &
  echo $! >"$dir/moto.pid"
fi
for _ in $(seq 1 100); do
  if curl -fs -o /dev/null "$endpoint/moto-api/"; then
    break
  fi
  sleep 0.1
done
# The bucket (moto takes an unsigned request; 409 when it exists).
code=$(curl -s -o /dev/null -w '%{http_code}' -X PUT "$endpoint/styledem-test")
case $code in
  200 | 409) ;;
  *)
    echo "the S3 server did not create the bucket (HTTP $code); its log:" >&2
    cat "$dir/moto.log" >&2
    exit 1
    ;;
esac
echo "$endpoint"
