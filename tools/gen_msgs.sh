#!/usr/bin/env bash
# Generate the Python classes of msg/*.msg, *.srv and *.action into build/gen/tube_arrange,
# an importable package `tube_arrange` (tube_arrange.msg, tube_arrange.srv). Never committed.
set -euo pipefail
top=$(cd "$(dirname "$0")/.." && pwd)
pkg=tube_arrange
out="$top/build/gen/$pkg"
tmp="$top/build/gen-action"
rm -rf "$out" "$tmp"
mkdir -p "$out/msg" "$out/srv" "$tmp"
py=/usr/bin/python3
for a in "$top"/msg/*.action; do
  [ -e "$a" ] || continue
  "$py" /usr/lib/actionlib_msgs/genaction.py -o "$tmp" "$a" >/dev/null
done
inc="-I$pkg:$top/msg -I$pkg:$tmp"
for d in std_msgs geometry_msgs sensor_msgs actionlib_msgs visualization_msgs; do
  inc="$inc -I$d:/usr/share/$d/msg"
done
msgs=$(ls "$top"/msg/*.msg "$tmp"/*.msg 2>/dev/null || true)
srvs=$(ls "$top"/msg/*.srv 2>/dev/null || true)
# shellcheck disable=SC2086
[ -z "$msgs" ] || "$py" /usr/lib/genpy/genmsg_py.py -p "$pkg" -o "$out/msg" $inc $msgs
# shellcheck disable=SC2086
[ -z "$srvs" ] || "$py" /usr/lib/genpy/gensrv_py.py -p "$pkg" -o "$out/srv" $inc $srvs
"$py" /usr/lib/genpy/genmsg_py.py --initpy -p "$pkg" -o "$out/msg"
"$py" /usr/lib/genpy/gensrv_py.py --initpy -p "$pkg" -o "$out/srv"
printf '"""Generated from msg/ by tools/gen_msgs.sh; do not edit."""\n' > "$out/__init__.py"
rm -rf "$tmp"
