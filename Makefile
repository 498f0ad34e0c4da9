# `make demo` and `make test` each bootstrap .venv on their own (Debian packages included).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
APT_PKGS := libusb-1.0-0
VENV_GB ?= 8
# `make test` runs the test files on TEST_WORKERS processes (pytest-xdist), one torch thread each: most tests
# are single-threaded `dsviz` subprocesses, so one process per core roughly halves the wall time on 2 cores
TEST_WORKERS ?= 2
TEST_APT_PKGS := chromium  # the browser tests drive Debian's chromium; nothing needs chromium-driver

export RERUN_TELEMETRY_ENABLED := false
export GRADIO_ANALYTICS_ENABLED := False
export HF_HUB_OFFLINE := 1
export MPLBACKEND := Agg

.PHONY: demo test setup apt bench clean

apt:
	@missing=""; for p in $(APT_PKGS) $(EXTRA_APT); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory apt
	@# a fresh venv is ~8 GB (torch's CUDA build with its NVIDIA libraries is 4.4 GB): say so before pip dies half-way with ENOSPC
	@test -x $(BIN)/python || { free=$$(df -Pk . | awk 'NR==2 {print int($$4 / 1048576)}'); \
	  if [ "$$free" -lt $(VENV_GB) ]; then echo "make: the virtual environment needs about $(VENV_GB) GB, only $$free GB free here (dsviz's scene cache, ~/.cache/dsviz/synthetic, may be removed)" >&2; exit 1; fi; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q --disable-pip-version-check -e ".[dev]" torch==2.14.1 torchvision==0.29.1
	touch $(STAMP)

setup: $(STAMP)

# make demo ARGS="--rerun-spawn"  (or --rerun-connect URL, --steps N, --from-scratch: `dsviz demo-run --help`)
demo: $(STAMP)
	$(BIN)/dsviz demo-run $(ARGS)

test: $(STAMP)
	@$(MAKE) --no-print-directory apt EXTRA_APT="$(TEST_APT_PKGS)"
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_inference.py

clean:
	rm -rf $(VENV) runs
