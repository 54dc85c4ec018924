#!/usr/bin/env bash
# Start (or reuse) a throwaway PostgreSQL server on loopback for the tuning tests, and print its URL.
#
#   bash .ci/postgres.sh          start it (or reuse a running one); prints one line on stdout:
#                                 HRLPC_TEST_POSTGRES_URL=postgresql://postgres@127.0.0.1:54329/hrlpc_test
#   export "$(bash .ci/postgres.sh)"     ... and put it in the environment of the tests
#   bash .ci/postgres.sh stop     stop the server (its data stays; the next start reuses it)
#
# Settings (environment): HRLPC_PG_PORT (54329), HRLPC_PG_DIR (${TMPDIR:-/tmp}/hrlpc_postgres: data, log, socket),
# HRLPC_PG_DB (hrlpc_test). The server trusts every local connection: it is for tests only, never for real data.
# Run as root (the server then runs as the `postgres` system user, created if missing) or as any other user.
# Messages go to stderr; only the URL line goes to stdout.
set -euo pipefail

PORT="${HRLPC_PG_PORT:-54329}"
BASE="${HRLPC_PG_DIR:-${TMPDIR:-/tmp}/hrlpc_postgres}"
DB="${HRLPC_PG_DB:-hrlpc_test}"
DATA="$BASE/data"
LOG="$BASE/server.log"
SOCKET_DIR="$BASE/socket"
URL="postgresql://postgres@127.0.0.1:$PORT/$DB"

say() { echo "postgres.sh: $*" >&2; }
die() {
    say "$*"
    exit 1
}

# The server binaries: the folder of the pg_ctl on PATH (links followed), else the newest /usr/lib/postgresql/*/bin.
if command -v pg_ctl >/dev/null 2>&1; then
    BIN="$(dirname "$(readlink -f "$(command -v pg_ctl)")")"
else
    BIN="$(find /usr/lib/postgresql -maxdepth 2 -name bin -type d 2>/dev/null | sort -V | tail -n 1)"
    [ -n "$BIN" ] && [ -x "$BIN/pg_ctl" ] ||
        die "no PostgreSQL server binaries found (pg_ctl, initdb); install them, e.g. apt-get install postgresql"
fi
for tool in initdb pg_isready psql; do
    [ -x "$BIN/$tool" ] || die "$BIN/$tool not found: install the PostgreSQL server (apt-get install postgresql)"
done
PSQL="$BIN/psql"

# Run a server command as the `postgres` user when we are root (PostgreSQL refuses to run as root), without the
# lock's file descriptor 9 (a server that inherited it would hold the lock for ever).
if [ "$(id -u)" -eq 0 ]; then
    if ! id -u postgres >/dev/null 2>&1; then
        say "creating the system user postgres"
        useradd --system --user-group --home-dir "$BASE" --shell /bin/bash postgres
    fi
    OWNER=postgres
    as_owner() { (cd / && runuser -u postgres -- "$@" 9>&-); }
else
    OWNER="$(id -un)"
    as_owner() { (cd / && "$@" 9>&-); }
fi

running() { "$BIN/pg_isready" -q -h 127.0.0.1 -p "$PORT" >/dev/null 2>&1; }

if [ "${1:-start}" = "stop" ]; then
    if [ -f "$DATA/postmaster.pid" ]; then
        as_owner "$BIN/pg_ctl" -D "$DATA" -m fast -w stop >&2 || die "could not stop the server (see $LOG)"
    else
        say "no server of ours is running in $DATA"
    fi
    exit 0
fi
[ "${1:-start}" = "start" ] || die "unknown command ${1}: use start (default) or stop"

# One start at a time (parallel test workers may call this together).
mkdir -p "$BASE"
exec 9>"$BASE.lock"
flock 9

mkdir -p "$SOCKET_DIR"
[ "$OWNER" = postgres ] && chown postgres: "$BASE" "$SOCKET_DIR"
chmod 755 "$BASE"

if running; then
    say "reusing the server already running on 127.0.0.1:$PORT"
else
    if [ ! -s "$DATA/PG_VERSION" ]; then
        say "creating a database cluster in $DATA"
        rm -rf "$DATA"
        mkdir -p "$DATA"
        [ "$OWNER" = postgres ] && chown postgres: "$DATA"
        chmod 700 "$DATA"
        as_owner "$BIN/initdb" -D "$DATA" -U postgres --auth=trust -E UTF8 >"$BASE/initdb.log" 2>&1 ||
            die "initdb failed: $(tail -n 5 "$BASE/initdb.log")"
    fi
    touch "$LOG"
    [ "$OWNER" = postgres ] && chown postgres: "$LOG"
    say "starting PostgreSQL on 127.0.0.1:$PORT (log: $LOG)"
    if ! as_owner "$BIN/pg_ctl" -D "$DATA" -l "$LOG" -w -t 60 \
        -o "-c listen_addresses=127.0.0.1 -p $PORT -c unix_socket_directories=$SOCKET_DIR" start >&2; then
        die "the server did not start (is port $PORT taken? set HRLPC_PG_PORT). Log: $(tail -n 5 "$LOG")"
    fi
fi

# Create the test database if it is missing.
if ! "$PSQL" -h 127.0.0.1 -p "$PORT" -U postgres -d postgres -tAc "SELECT 1 FROM pg_database WHERE datname = '$DB'" |
    grep -q 1; then
    say "creating database $DB"
    "$PSQL" -h 127.0.0.1 -p "$PORT" -U postgres -d postgres -qc "CREATE DATABASE \"$DB\"" >&2 ||
        die "could not create database $DB"
fi

export HRLPC_TEST_POSTGRES_URL="$URL"
echo "HRLPC_TEST_POSTGRES_URL=$URL"
