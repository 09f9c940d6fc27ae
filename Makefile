# The two commands of a newcomer: `make demo` and `make test`. Each builds its own
# virtual environment in .venv/ from the pinned requirements.txt.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

export PYTHONDONTWRITEBYTECODE = 1
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: venv test demo bench lock clean bags

$(STAMP): requirements.txt setup.py setup.cfg package.xml pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider test

demo: $(STAMP)
	$(VENV)/bin/ms-demo

bench: $(STAMP)
	$(VENV)/bin/ms-bench

bags: $(STAMP)
	$(PY) -m ms_ros.synth.make_bundled_bags

lock: $(STAMP)
	(echo "# The one place where versions are pinned (a full lock of the venv that make creates)."; \
	 echo "# Regenerate: make lock"; \
	 $(PY) -m pip freeze --all | grep -v '^-e' | grep -vi '^ms.ros' | grep -v '^pip==' \
	   | grep -vE $(ROS_EMBEDDED)) > requirements.txt

# Python packages that the ROS wheels carry inside them (not separate PyPI distributions).
ROS_EMBEDDED := '_msgs==|_srvs==|_interfaces==|^rclpy==|^rcutils==|^rmw_dds_common==|^rosidl_'

clean:
	rm -rf $(VENV) build *.egg-info out
