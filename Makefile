# The two commands the README opens with:
#   make demo   set up .venv if needed, then run the main job on the built-in default scene
#   make test   set up .venv if needed, then run the whole test suite
# Everything is installed into the project's own virtualenv from pinned versions; nothing on the
# machine is touched. Warp's compiled kernels are cached in .cache/warp (kept between runs).

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# ROS 2 from PyPI wheels: ament_index finds the message packages under the venv's share/ only
# when told where the prefix is; tests talk over localhost only.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export GFEM_KERNEL_CACHE := $(abspath .cache/warp)
export PYTHONUNBUFFERED := 1

.PHONY: demo test venv bench clean

demo: $(STAMP)
	$(BIN)/gfem demo

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench: $(STAMP)
	$(BIN)/gfem bench step --resolutions 5k --steps 20 --out docs/bench_step_cpu.json --markdown docs/bench_step_cpu.md

venv: $(STAMP)

# tf2_msgs (the node broadcasts /tf with it) has no wheel for Jazzy: tools/build_tf2_msgs.py
# generates it with the wheels' rosidl generators and compiles it with gcc/g++ into the venv
# (about 10 s; a no-op when current). It needs gcc, g++ and Python's headers; where it fails the
# set-up goes on and the node records /tf without broadcasting it (it says so once at start-up).
TF2_MSGS := tools/build_tf2_msgs.py gfem_ros/recording/definitions/tf2_msgs/msg/TFMessage.msg

$(STAMP): requirements.txt constraints.txt setup.py setup.cfg $(TF2_MSGS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python tools/build_tf2_msgs.py || echo "tf2_msgs not built (see above): gfem_node will record /tf but not broadcast it"
	touch $(STAMP)

clean:
	rm -rf $(VENV) .cache build *.egg-info
