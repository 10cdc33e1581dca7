#!/usr/bin/env bash
# Make sure an MQTT broker (Mosquitto) answers on 127.0.0.1:1883 for the test suite.
#
#   1. already answering          -> nothing to do
#   2. installed, not running     -> start it with the system configuration, as a daemon
#   3. not installed (fresh host) -> apt-get install mosquitto, then start it
#
# Prints one line saying what it did. Exits non-zero with a message on stderr if the broker
# still does not answer: the MQTT tests must fail, not skip, without a broker.
set -euo pipefail

HOST=127.0.0.1
PORT=1883
WAIT_SECONDS=20
CONF=/etc/mosquitto/mosquitto.conf

die() { echo "ensure-mosquitto: ERROR: $*" >&2; exit 1; }

# Run a command as root: directly, or through sudo.
as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@" || die "need root (or sudo): $*"; fi; }

answers() {
    (exec 3<>"/dev/tcp/$HOST/$PORT") >/dev/null 2>&1
}

mosquitto_bin() {
    command -v mosquitto || { [ -x /usr/sbin/mosquitto ] && echo /usr/sbin/mosquitto; } || true
}

start_broker() {
    local bin
    bin=$(mosquitto_bin)
    [ -n "$bin" ] || die "no mosquitto binary found"
    if [ -f "$CONF" ]; then
        as_root mkdir -p /run/mosquitto /var/lib/mosquitto /var/log/mosquitto
        as_root chown mosquitto: /run/mosquitto /var/lib/mosquitto /var/log/mosquitto 2>/dev/null || true
        as_root "$bin" -d -c "$CONF" || die "$bin -d -c $CONF failed"
    else
        as_root "$bin" -d -p "$PORT" || die "$bin -d -p $PORT failed"
    fi
}

if answers; then
    action="Mosquitto was already running on $HOST:$PORT"
elif [ -n "$(mosquitto_bin)" ]; then
    start_broker
    action="started the installed Mosquitto"
else
    command -v apt-get >/dev/null 2>&1 \
        || die "Mosquitto is not installed and apt-get is not available: install it and make it" \
               "listen on $HOST:$PORT"
    echo "ensure-mosquitto: Mosquitto not found; installing it with apt-get ..." >&2
    as_root apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto >/dev/null
    start_broker
    action="installed and started Mosquitto"
fi

waited=0
until answers; do
    [ "$waited" -lt "$WAIT_SECONDS" ] || die "Mosquitto does not answer on $HOST:$PORT after ${WAIT_SECONDS}s ($action)"
    sleep 1
    waited=$((waited + 1))
done
echo "ensure-mosquitto: $action; answering on $HOST:$PORT."
