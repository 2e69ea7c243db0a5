#!/usr/bin/env bash
# Install the Debian packages of tools/apt-packages.txt when any is missing (idempotent, quiet).
set -euo pipefail
list="$(dirname "$0")/apt-packages.txt"
missing=()
while read -r p; do
  [ -n "$p" ] || continue
  case "$p" in \#*) continue ;; esac
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done < "$list"
[ ${#missing[@]} -eq 0 ] && exit 0
echo "setup: installing Debian packages: ${missing[*]}"
sudo_=""
[ "$(id -u)" -eq 0 ] || sudo_="sudo"
$sudo_ apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
