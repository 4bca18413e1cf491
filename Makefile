# Set-up in two commands: `make demo` and `make test` (each runs `make setup` first when needed).
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-done
GL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1
export OMP_NUM_THREADS ?= 1
export MUJOCO_GL ?= egl

.PHONY: setup test lint demo bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	@missing=""; for p in $(GL_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ] && command -v apt-get >/dev/null; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt torch==2.13.0
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev,hf,flower]'
	$(PY) -m pip install -q --disable-pip-version-check --no-deps robosuite==1.5.2
	$(PY) -c "import torch; assert torch.__version__.startswith('2.13.0') and not torch.version.cuda, torch.__version__"
	touch $(STAMP)

lint: setup
	$(VENV)/bin/ruff check forgevla_cli tests pipelines samples
	$(VENV)/bin/ruff format --check forgevla_cli tests pipelines samples
	$(VENV)/bin/mypy

test: lint
	$(VENV)/bin/pytest -q

demo: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" bash pipelines/demo.sh

bench: setup
	$(PY) pipelines/bench/ingest.py
	$(PY) pipelines/bench/sim.py

clean:
	rm -rf build .pytest_cache .mypy_cache .ruff_cache
