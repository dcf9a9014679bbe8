#!/usr/bin/env bash
# Installs Debian's chromium and postgresql when absent (as root, apt-get); a no-op when present.
# The tests start their own PostgreSQL server on a temporary directory: nothing is started here.
set -euo pipefail

missing=()
command -v chromium >/dev/null 2>&1 || [ -x /usr/bin/chromium ] || missing+=(chromium)
if ! compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null && ! command -v initdb >/dev/null 2>&1; then
    missing+=(postgresql)
fi

if [ ${#missing[@]} -eq 0 ]; then
    echo "system deps: chromium and postgresql present"
    exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "system deps: missing ${missing[*]}; run as root or install them: apt-get install ${missing[*]}" >&2
    exit 1
fi

echo "system deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -q
apt-get install -y -q "${missing[@]}"
# Debian's postgresql package starts a cluster of its own; the tests never use it.
