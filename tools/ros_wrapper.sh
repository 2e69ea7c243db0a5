#!/usr/bin/env bash
# Installed by `make setup` as .venv/bin/{rosservice,rostopic,rosmsg,rossrv,rosnode,roscore,rosparam}:
# runs the Debian ROS tool with the venv's Python so that it sees the generated tube_arrange messages.
here=$(cd "$(dirname "$0")" && pwd)
top=$(cd "$here/../.." && pwd)
export ROS_PACKAGE_PATH="$top:/usr/share${ROS_PACKAGE_PATH:+:$ROS_PACKAGE_PATH}"
export ROS_MASTER_URI="${ROS_MASTER_URI:-http://127.0.0.1:11311}"
export ROS_IP="${ROS_IP:-127.0.0.1}"
exec "$here/python" "/usr/bin/$(basename "$0")" "$@"
