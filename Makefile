# aamr-pipeline — `make demo` and `make test` work on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEMO_DATA := data/soergel-sim
DEMO_RUN  := runs/soergel-sim

.PHONY: install system-deps demo readme test bench lint clean

install: $(STAMP)

# open3d needs libusb-1.0 at import time.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing libusb-1.0-0 (needed by open3d) with apt-get"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "error: open3d needs the system library libusb-1.0; install it (Debian/Ubuntu: sudo apt-get install libusb-1.0-0) and run make again" >&2; \
	    exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml constraints.txt | system-deps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

demo: system-deps $(STAMP)
	$(VENV)/bin/aamr run $(DEMO_DATA) --out $(DEMO_RUN) --export
	$(VENV)/bin/aamr preview $(DEMO_DATA) --out $(DEMO_RUN)/dataset-preview.rrd
	@echo "report: $(DEMO_RUN)/report/report.md (figures in $(DEMO_RUN)/report/figures/)"
	@echo "open the run in the Rerun viewer: $(VENV)/bin/aamr view $(DEMO_RUN)   (--web on a headless machine)"
	@echo "the dataset's ground truth: $(VENV)/bin/rerun $(DEMO_RUN)/dataset-preview.rrd"
	@echo "GIS files (QGIS, CloudCompare, PDAL): $(DEMO_RUN)/export/ (cloud.laz, dem.tif, run.gpkg, terrain_simplified.ply)"

# The README's Table 1 on the bundled sample, from the demo's run (tests/test_report.py
# checks that the two agree).
readme: demo
	$(PY) docs/readme_table1.py $(DEMO_RUN) README.md

# The test files run on one worker per core and one more (pytest-xdist), each file on one
# worker: some tests wait on the commands they start (replays in real time, schedulers),
# and the extra worker fills that time. The suite is bound by CPU: two workers per core
# took longer on two cores, more processes sharing the machine's memory at once.
TEST_WORKERS ?= $(shell python3 -c 'import os; print(len(os.sched_getaffinity(0)) + 1)')
test: system-deps $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile

# Every bench that runs unattended, each recording its figures in bench/results/; then
# docs/performance.md written from them.
bench: system-deps $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[test,bench]'
	$(PY) bench/bench_synth.py
	$(PY) bench/bench_ingest.py
	$(PY) bench/bench_model.py
	$(PY) bench/bench_pipeline.py
	$(PY) bench/bench_simulate.py
	$(PY) bench/bench_pfc_policies.py --doc docs/control.md
	$(PY) bench/bench_pfc_nmpc.py
	$(PY) bench/bench_qp.py
	$(PY) bench/bench_cores.py
	$(PY) bench/bench_batch.py
	$(PY) bench/bench_startup.py
	$(PY) bench/bench_table1.py seeds --doc docs/control.md
	$(PY) bench/bench_stability_ceiling.py --doc docs/control.md
	$(PY) bench/bench_plane_noise.py
	$(PY) bench/bench_table1.py sensitivity --doc docs/control.md
	$(PY) bench/bench_planes.py
	$(PY) bench/bench_ground_online.py
	$(PY) bench/bench_replay.py
	$(PY) bench/bench_rosbag.py
	$(PY) bench/bench_export.py
	$(PY) bench/bench_calibrate.py --doc
	$(PY) bench/bench_tyre_map.py --rerun docs/figures/tyre-map.json --out docs/figures/tyre-map --readme docs/control.md --summary README.md
	$(PY) bench/bench_tyre_numerics.py --out docs/figures/tyre-numerics.json
	$(PY) bench/figure_model_rejection.py
	$(PY) bench/performance.py

lint: $(STAMP)
	$(VENV)/bin/ruff check aamr_pipeline cli tests bench docs
	$(VENV)/bin/mypy aamr_pipeline cli

clean:
	rm -rf runs .pytest_cache .ruff_cache
