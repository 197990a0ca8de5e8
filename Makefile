# The pip route: everything in a local virtual environment, no ROS install needed.
#   make demo   - the closed-loop demo (creates .venv on first use)
#   make test   - the whole test suite (creates .venv on first use)
# Users with ROS 2 Jazzy installed use colcon instead (see README.md).

PYTHON ?= python3
# One venv per interpreter: `make test PYTHON=python3.12` builds and uses .venv-python3.12.
VENV   ?= $(if $(filter python3,$(PYTHON)),.venv,.venv-$(notdir $(PYTHON)))
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Isolate DDS: a random domain per run, discovery on this machine only.
ROS_ENV = ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(shuf -i 1-100 -n 1)} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
          AMENT_PREFIX_PATH=$(abspath $(VENV)) MUJOCO_GL=$${MUJOCO_GL:-egl} \
          FASTRTPS_DEFAULT_PROFILES_FILE=$${FASTRTPS_DEFAULT_PROFILES_FILE:-$(abspath config/fastdds_profile.xml)}

.PHONY: venv demo test bench clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-ros.txt requirements-dev.txt setup.py setup.cfg package.xml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt -r requirements-ros.txt -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	$(PY) tools/build_ros_msgs.py   # tf2_msgs: no wheel on PyPI, built against the ROS wheels
	touch $@

# The scenario suite's headline: every scenario, the CNN (alone and with part alignment) and the
# classical baseline, 2 trials each.
DEMO_ARGS ?= --scenario all --methods cnn,cnn_aligned,orb --trials 2 --timeout 10

demo: $(STAMP)
	$(ROS_ENV) $(VENV)/bin/cnn_ibvs demo $(DEMO_ARGS)

test: $(STAMP)
	$(ROS_ENV) $(PY) -m pytest $(PYTEST_ARGS)   # testpaths = test (pytest.ini); PYTEST_ARGS="test/test_x.py" runs one file

bench: $(STAMP)
	$(ROS_ENV) $(VENV)/bin/cnn_ibvs bench-sim
	$(ROS_ENV) $(VENV)/bin/cnn_ibvs bench-net
	$(ROS_ENV) $(VENV)/bin/cnn_ibvs bench-loop

clean:
	rm -rf $(VENV) build install log .pytest_cache

# The suite on a ROS 2 Jazzy machine's Python stack (docs/install.md): PyPI stand-ins for
# Ubuntu 24.04's apt numpy 1.26 / OpenCV 4.6 / ..., plus only requirements-ros-system.txt.
SYS_VENV := .venv-ros-system
SYS_PIP  := $(SYS_VENV)/bin/python -m pip install --quiet -c tools/ubuntu-noble-python.txt
.PHONY: test-ros-system
$(SYS_VENV)/.installed: tools/ubuntu-noble-python.txt requirements-ros-system.txt constraints-ros-system.txt requirements-ros.txt requirements-dev.txt setup.py package.xml
	$(PYTHON) -m venv $(SYS_VENV)
	$(SYS_PIP) --upgrade pip
	$(SYS_PIP) -r tools/ubuntu-noble-python.txt
	$(SYS_PIP) $$(grep '^torch' requirements.txt) -r requirements-ros-system.txt -r requirements-ros.txt -r requirements-dev.txt
	$(SYS_PIP) --no-deps -e .
	PIP_CONSTRAINT=$(abspath tools/ubuntu-noble-python.txt) $(SYS_VENV)/bin/python tools/build_ros_msgs.py
	$(SYS_VENV)/bin/python -c "import numpy, cv2; assert numpy.__version__.startswith('1.26') and cv2.__version__.startswith('4.6'), (numpy.__version__, cv2.__version__)"
	touch $@
test-ros-system: $(SYS_VENV)/.installed
	$(ROS_ENV) AMENT_PREFIX_PATH=$(abspath $(SYS_VENV)) $(SYS_VENV)/bin/python -m pytest $(PYTEST_ARGS)
