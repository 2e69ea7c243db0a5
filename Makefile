# One-command setup, demo and tests on a fresh Debian bookworm machine.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
SITE := $(VENV)/lib/python3.11/site-packages
ROS_TOOLS := rosservice rostopic rosmsg rossrv rosnode rosparam roscore
MSG_SRC := $(wildcard msg/*.msg msg/*.srv msg/*.action)
export ROS_IP ?= 127.0.0.1
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup demo test bench clean system
.DEFAULT_GOAL := setup

setup: system $(VENV)/.pip-stamp $(VENV)/.install-stamp build/gen/.stamp build/.numba-stamp

system:
	@bash tools/setup_system.sh

$(VENV)/bin/python:
	@/usr/bin/python3 -m venv --system-site-packages $(VENV)

$(VENV)/.pip-stamp: requirements.txt | $(VENV)/bin/python
	@echo "setup: installing Python packages into $(VENV)"
	@$(PY) -m pip install -q --disable-pip-version-check --upgrade "pip>=25"
	@$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	@touch $@

$(VENV)/.install-stamp: setup.py package.xml tools/ros_wrapper.sh | $(VENV)/.pip-stamp
	@$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e . >/dev/null
	@for t in $(ROS_TOOLS); do cp tools/ros_wrapper.sh $(VENV)/bin/$$t; done
	@touch $@

build/gen/.stamp: $(MSG_SRC) $(wildcard src/*/*.proto src/*/*/*.proto tools/gen_proto.sh) tools/gen_msgs.sh | $(VENV)/.install-stamp
	@bash tools/gen_msgs.sh
	@[ ! -f tools/gen_proto.sh ] || bash tools/gen_proto.sh
	@echo "$(CURDIR)/build/gen" > $(SITE)/tube_arrange_msgs.pth
	@touch $@

# numba compiles the task planner's beam search (task/beam.py) once into its cache (5 s), not in a plan's budget
build/.numba-stamp: src/tube_planner_daemon/task/beam.py | $(VENV)/.install-stamp
	@mkdir -p build && $(PY) -c "from tube_planner_daemon.task.beam import warm_up; warm_up()"
	@touch $@

demo: setup
	@$(PY) -m launch_py.demo

test: setup
	@$(PY) -m pytest

bench: setup
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build $(VENV) .pytest_cache .hypothesis
