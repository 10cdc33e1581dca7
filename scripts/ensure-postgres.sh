#!/usr/bin/env bash
# Make sure a PostgreSQL server answers on 127.0.0.1:5432 for the test suite, with a database
# `test` that user `postgres` can reach without a password.
#
#   1. already answering          -> only make sure database `test` exists
#   2. installed, not running     -> pg_ctlcluster ... main start
#   3. not installed (fresh host) -> apt-get install postgresql, start it, trust 127.0.0.1 for
#                                    user postgres in pg_hba.conf if it is not trusted yet
#
# Prints one line saying what it did. Exits non-zero with a message on stderr if PostgreSQL
# still does not answer: the test suite must fail, not skip, without PostgreSQL.
set -euo pipefail

HOST=127.0.0.1
PORT=5432
TEST_DB=test
WAIT_SECONDS=30

die() {
    echo "ensure-postgres: ERROR: $*" >&2
    exit 1
}

# Run a command as root (directly, or through sudo when not root).
as_root() {
    if [ "$(id -u)" -eq 0 ]; then
        "$@"
    elif command -v sudo >/dev/null 2>&1; then
        sudo "$@"
    else
        die "need root (or sudo) to run: $*"
    fi
}

answers() {
    pg_isready -q -h "$HOST" -p "$PORT" >/dev/null 2>&1
}

cluster_version() {
    [ -d /etc/postgresql ] || die "/etc/postgresql does not exist: no PostgreSQL cluster found"
    local version
    version=$(ls /etc/postgresql | head -1)
    [ -n "$version" ] || die "/etc/postgresql is empty: no PostgreSQL cluster found"
    echo "$version"
}

start_cluster() {
    local version output
    version=$(cluster_version) || exit 1
    if ! output=$(as_root pg_ctlcluster --skip-systemctl-redirect "$version" main start 2>&1); then
        case "$output" in
            *"already running"*) ;;
            *) die "pg_ctlcluster $version main start failed: $output" ;;
        esac
    fi
}

# Trust 127.0.0.1 for user postgres, unless pg_hba.conf already does: pg_hba.conf is
# first-match, so look at the first host line that covers postgres from 127.0.0.1.
ensure_trust() {
    local version hba
    version=$(cluster_version) || exit 1
    hba=/etc/postgresql/$version/main/pg_hba.conf
    [ -f "$hba" ] || die "$hba not found"
    if as_root awk '
        ($1 == "host" || $1 == "hostnossl") && ($2 == "all" || $2 == "postgres") &&
        ($3 == "all" || $3 == "postgres") &&
        ($4 == "127.0.0.1/32" || $4 == "0.0.0.0/0" || $4 == "all") { seen = 1; rc = ($5 != "trust"); exit }
        END { exit seen ? rc : 1 }' "$hba"; then
        return 1 # nothing changed
    fi
    # pg_hba.conf is first-match: the trust line must come before any other host line.
    as_root sed -i '1i host all postgres 127.0.0.1/32 trust' "$hba" || die "could not edit $hba"
    as_root pg_ctlcluster --skip-systemctl-redirect "$version" main reload \
        || die "pg_ctlcluster $version main reload failed"
    return 0
}

wait_until_answers() {
    local waited=0
    until answers; do
        if [ "$waited" -ge "$WAIT_SECONDS" ]; then
            return 1
        fi
        sleep 1
        waited=$((waited + 1))
    done
}

ensure_test_db() {
    local exists
    exists=$(psql -h "$HOST" -p "$PORT" -U postgres -w -d postgres -tAc \
        "SELECT 1 FROM pg_database WHERE datname='$TEST_DB'" 2>&1) \
        || die "PostgreSQL answers on $HOST:$PORT but user postgres cannot log in without a" \
               "password (configure trust for 127.0.0.1 in pg_hba.conf or set PGPASSWORD): $exists"
    if [ "$exists" = 1 ]; then
        return 1
    fi
    psql -h "$HOST" -p "$PORT" -U postgres -w -d postgres -qc "CREATE DATABASE \"$TEST_DB\"" \
        || die "could not create database $TEST_DB"
    return 0
}

action=""
trusted=""
if answers; then
    action="PostgreSQL was already running on $HOST:$PORT"
elif command -v pg_ctlcluster >/dev/null 2>&1; then
    start_cluster
    action="started the installed PostgreSQL cluster $(cluster_version)/main"
else
    command -v apt-get >/dev/null 2>&1 \
        || die "PostgreSQL is not installed and apt-get is not available: install PostgreSQL" \
               "and make it listen on $HOST:$PORT"
    echo "ensure-postgres: PostgreSQL not found; installing it with apt-get ..." >&2
    as_root apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
    command -v pg_ctlcluster >/dev/null 2>&1 || die "apt-get installed no pg_ctlcluster"
    start_cluster
    wait_until_answers || die "PostgreSQL was installed but does not answer on $HOST:$PORT"
    if ensure_trust; then
        trusted=", trusted 127.0.0.1 for user postgres"
    fi
    action="installed PostgreSQL and started cluster $(cluster_version)/main$trusted"
fi

wait_until_answers \
    || die "PostgreSQL does not answer on $HOST:$PORT after ${WAIT_SECONDS}s ($action)"

if ensure_test_db; then
    db_note="created database $TEST_DB"
else
    db_note="database $TEST_DB exists"
fi
echo "ensure-postgres: $action; $db_note."
