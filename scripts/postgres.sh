#!/usr/bin/env bash
# A private PostgreSQL server for the tests: its own data directory and a Unix socket in DIR,
# no TCP port, trust authentication for local connections. Installs Debian's server package
# if it is missing (as root, with apt-get). The server runs as the `postgres` user when this
# script runs as root (PostgreSQL refuses to run as root).
#
#   scripts/postgres.sh start DIR   initialise DIR if new, start, print the admin URL
#   scripts/postgres.sh stop DIR    stop the server of DIR
#
# The admin URL is postgres:///postgres?host=DIR&user=USER: the tests make one database per
# test on it (BOPAH_TEST_DATABASE_URL) and drop nothing; remove DIR after `stop`. The tests'
# server skips fsync; with BOPAH_PG_DURABLE=1 it keeps PostgreSQL's durable defaults (fsync,
# synchronous commit), as `bopah bench queue` is measured against SQLite's synchronous=FULL.
set -euo pipefail
cmd=${1:?start or stop}
dir=${2:?a directory}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)

bin=""
for d in /usr/lib/postgresql/*/bin; do
  [ -x "$d/pg_ctl" ] && bin=$d
done
if [ -z "$bin" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql) >&2
    for d in /usr/lib/postgresql/*/bin; do
      [ -x "$d/pg_ctl" ] && bin=$d
    done
  fi
  [ -n "$bin" ] || { echo "no PostgreSQL server found (install Debian's postgresql package)" >&2; exit 1; }
fi

if [ "$(id -u)" = 0 ]; then
  user=postgres
  chown -R postgres "$dir"
  as() { runuser -u postgres -- "$@"; }
else
  user=$(id -un)
  as() { "$@"; }
fi

case "$cmd" in
  start)
    if [ ! -f "$dir/data/PG_VERSION" ]; then
      as "$bin/initdb" -D "$dir/data" -U "$user" -A trust --no-sync >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; exit 1; }
    fi
    opts="-c listen_addresses='' -c unix_socket_directories='$dir' -c max_connections=400"
    if [ "${BOPAH_PG_DURABLE:-0}" != 1 ]; then
      opts="$opts -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
    fi
    as "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 -o "$opts" start >&2 \
      || { cat "$dir/server.log" >&2; exit 1; }
    echo "postgres:///postgres?host=$dir&user=$user"
    ;;
  stop)
    as "$bin/pg_ctl" -D "$dir/data" -m fast -w stop >&2
    ;;
  *)
    echo "usage: $0 start|stop DIR" >&2
    exit 2
    ;;
esac
