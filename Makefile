# Two commands do all the set-up: `make demo` and `make test`.
# Each creates .venv/ at the repo root if missing and installs the project (editable) into it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check -q

.PHONY: demo test bench docs clean

$(PY):
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(PY)
	$(PIP) install -e .
	@touch $@

# MAVProxy (the ground station tests/tools/test_mavproxy_gcs.py talks to) without its declared
# dependencies: they are for its GUI modules (vtk, opencv, wx: ~300 MB) that a headless session never
# loads; pymavlink and numpy it shares with us, pyserial is all it adds
MAVPROXY := MAVProxy==1.8.75 pyserial==3.5

$(VENV)/.installed-test: pyproject.toml | $(PY)
	$(PIP) install -e '.[test]'
	$(PIP) install --no-deps $(MAVPROXY)
	@touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(VENV)/bin/uav-fly --scenario paper --plots out/plots

# one pytest worker per core (at most 4), whole files per worker: a module's flights (its fixtures) are
# flown once; on CI's 2 cores the suite takes about half the time of one process
test: $(VENV)/.installed-test
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist loadfile

bench: $(VENV)/.installed
	$(VENV)/bin/uav-bench sitl --json out/bench_sitl.json
	$(VENV)/bin/uav-bench learner --json out/bench_learner.json
	$(VENV)/bin/uav-bench loop --json out/bench_loop.json
	$(VENV)/bin/uav-bench telemetry --json out/bench_telemetry.json

# what docs/ shows, made again from fresh runs (a few minutes): the CLI reference from the programs'
# own --help (tests/docs checks it is today's), README's figure eight from a fresh paper flight's log,
# and docs/model-free.md's error-against-noise figure from its study
docs: $(VENV)/.installed
	$(PY) -m tools.cli_reference docs/cli.md
	$(VENV)/bin/uav-fly --scenario paper --no-zenoh --quiet --log out/docs/demo.mcap --plots out/docs/plots
	cp out/docs/plots/xy.png docs/figures/figure_eight.png
	$(VENV)/bin/uav-study noise --preset ekf-typical --png docs/figures/error_vs_noise.png --json out/docs/error_vs_noise.json

clean:
	rm -rf $(VENV) build *.egg-info
