# The two commands a fresh clone needs: `make demo` and `make test`. Both create .venv and install first.
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed
# llama.cpp's default native build crashes on these CPUs (AMX); build portable AVX2 kernels instead.
export CMAKE_ARGS ?= -DGGML_NATIVE=OFF -DGGML_AVX=ON -DGGML_AVX2=ON -DGGML_FMA=ON -DGGML_F16C=ON -DGGML_AVX512=OFF -DGGML_AMX_TILE=OFF -DGGML_AMX_INT8=OFF -DGGML_AMX_BF16=OFF
export MUJOCO_GL ?= egl

.PHONY: demo test test-slow lint install system-deps clean

$(PY):
	python3 -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(MAKE) system-deps
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -e ".[all,dev]"
	touch $(STAMP)

install: $(STAMP)

# Mesa EGL for offscreen MuJoCo rendering (installs only what is missing).
system-deps:
	bash scripts/system-deps.sh

demo: $(STAMP)
	$(VENV)/bin/pegboard demo

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache build *.egg-info src/*.egg-info
