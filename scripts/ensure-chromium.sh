#!/usr/bin/env bash
# Make sure Debian's Chromium is at /usr/bin/chromium for the browser tests (tests/test_page_*.py
# drive it through Playwright by its executable path; Playwright's own browser download is never
# used).
#
#   1. /usr/bin/chromium runs      -> nothing to do
#   2. missing (fresh host)        -> apt-get install chromium
#
# Prints one line saying what it did. Exits non-zero with a message on stderr if Chromium still
# does not run: the browser tests must fail, not skip, without it.
set -euo pipefail

CHROMIUM=/usr/bin/chromium

die() {
    echo "ensure-chromium: ERROR: $*" >&2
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

runs() {
    [ -x "$CHROMIUM" ] && "$CHROMIUM" --headless --no-sandbox --version >/dev/null 2>&1
}

if runs; then
    action="Chromium was already installed"
else
    command -v apt-get >/dev/null 2>&1 \
        || die "Chromium is not at $CHROMIUM and apt-get is not available: install Chromium there"
    echo "ensure-chromium: Chromium not found; installing it with apt-get ..." >&2
    as_root apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
    runs || die "apt-get installed chromium but $CHROMIUM --version fails"
    action="installed Chromium with apt-get"
fi
echo "ensure-chromium: $action ($("$CHROMIUM" --headless --no-sandbox --version 2>/dev/null))."
