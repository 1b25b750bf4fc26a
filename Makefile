# Two commands do everything on a fresh Debian machine (as root):
#   make demo   set up if needed, then run the main job
#   make test   set up if needed, then run the whole test suite
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Every package version the project is tested with (CPython 3.11, Linux x86-64): `make setup`
# installs exactly these; `make lock` refreshes them on purpose from pyproject.toml's ranges.
LOCK := constraints.txt
APT_PKGS := libportaudio2 libegl1 libgl1 libgles2 libegl-mesa0 libgl1-mesa-dri xvfb xauth

.PHONY: setup demo test bench clean system lock default-model ballroom-model gpu-check gpu-wheels

setup: $(STAMP)

# Debian libraries: PortAudio for sounddevice, Mesa EGL/GL for the renderer,
# Xvfb for the windowed test. Installed only when one is missing.
system:
	@missing=$$(for p in $(APT_PKGS); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:" $$missing; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml $(LOCK) | system
	@$(MAKE) --no-print-directory system
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q -c $(LOCK) --upgrade pip setuptools
	$(PY) -m pip install -q -c $(LOCK) -e '.[dev]'
	@touch $(STAMP)

# Resolve pyproject.toml's ranges afresh in a new environment and write what they gave as the
# lock; then run `make test` on it before committing the new constraints.txt.
lock:
	rm -rf .venv-lock && python3 -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q --upgrade pip setuptools
	.venv-lock/bin/python -m pip install -q -e '.[dev]'
	{ echo "# make lock: $$(date -u +%Y-%m-%d), $$(.venv-lock/bin/python -V), $$(uname -m)"; \
	  .venv-lock/bin/python -m pip freeze --all --exclude-editable | LC_ALL=C sort -f; } > $(LOCK)
	rm -rf .venv-lock
	@echo "wrote $(LOCK); make test installs it"

demo: setup
	$(VENV)/bin/midget demo

test: setup
	@$(MAKE) --no-print-directory system
	$(PY) -m pytest -q

# The shipped model (midget/weights/default): the small preset on the synthetic corpus,
# seed 0, one torch thread per stage (about 25 + 75 minutes on one core of a 2-core CPU).
DEFAULT_DATA := synthetic:600x32
DEFAULT_RUN := runs/default
default-model: setup
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train vqvae --preset small --data $(DEFAULT_DATA) --seed 0 \
	  --steps 2000 --pose rotations --contact-weight 1 --timing-weight 3 --out $(DEFAULT_RUN)/vqvae
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train gpt --vqvae $(DEFAULT_RUN)/vqvae --data $(DEFAULT_DATA) \
	  --seed 0 --steps 1000 --lookahead 0 --code-noise 0.15 --beat-input --beat-tracker pll \
	  --out $(DEFAULT_RUN)/gpt
	rm -rf midget/weights/default && cp -r $(DEFAULT_RUN)/gpt/bundle midget/weights/default
	$(VENV)/bin/python -c "from midget.bundle import update_info; update_info('midget/weights/default', guide_jerk=1.5)"
	$(VENV)/bin/midget selfcheck --record          # what it generates on this machine: `midget selfcheck` compares
	$(VENV)/bin/python -c "from midget.bundle import load_bundle; load_bundle('default'); print('installed midget/weights/default')"

# The ballroom model (midget/weights/ballroom, docs/ballroom.md): the default recipe (before its
# stage-1 timing term, which the ballroom model was not retrained with) with
# style tokens on Dance with Melody's train split alone (about 75 min on 2 cores); it dances
# plainly sampled by default (its bundle's beat_guide 0: guidance made it worse).
DWM := ../shared/data/dwm
BALLROOM_RUN := runs/ballroom
ballroom-model: setup
	$(VENV)/bin/midget data import-dwm $(DWM) --out $(BALLROOM_RUN)/corpus
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train vqvae --preset small --data aistpp:$(BALLROOM_RUN)/corpus \
	  --seed 0 --steps 2000 --pose rotations --contact-weight 1 --out $(BALLROOM_RUN)/vqvae
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train gpt --vqvae $(BALLROOM_RUN)/vqvae --data aistpp:$(BALLROOM_RUN)/corpus \
	  --seed 0 --steps 1000 --lookahead 0 --code-noise 0.15 --beat-input --beat-tracker pll --styles \
	  --out $(BALLROOM_RUN)/gpt
	rm -rf midget/weights/ballroom && cp -r $(BALLROOM_RUN)/gpt/bundle midget/weights/ballroom
	$(VENV)/bin/python -c "from midget.bundle import update_info, load_bundle; update_info('midget/weights/ballroom', beat_guide=0, guide_jerk=1.5); load_bundle('ballroom'); print('installed midget/weights/ballroom')"

bench: setup
	$(VENV)/bin/midget bench all

# Every CUDA check and benchmark in one short run (about 5 minutes on one H100), for a
# machine with a CUDA GPU and a Python that has PyTorch; no network needed there. The
# packages such an image lacks travel as wheels in .whl/ (aubio-ledfx, soundfile, soxr,
# cffi, pycparser for Python 3.12: `make gpu-wheels` here). Results go to $(GPU_OUT)/.
GPU_PY ?= python3
GPU_OUT ?= $(if $(OUT),$(OUT),gpu-check)
GPU_ENV = PYTHONPATH=$(CURDIR)$$( [ -d /tmp/midget-site ] && echo :/tmp/midget-site) PYTHONUNBUFFERED=1 \
	MIDGET_CACHE=/tmp/midget-cache
gpu-check:
	@mkdir -p $(GPU_OUT)
	@if ls .whl/*.whl >/dev/null 2>&1; then $(GPU_PY) -m pip install -q --no-index --no-deps --no-compile \
	  --no-cache-dir --upgrade --target /tmp/midget-site .whl/*.whl; fi
	nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $(GPU_OUT)/gpu.txt
	$(GPU_ENV) $(GPU_PY) -m pytest -q -s -m cuda tests/test_cuda.py 2>&1 | tee $(GPU_OUT)/tests.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench gpt --device cuda --presets small,paper --dancers 1,64,256,1024 \
	  2>&1 | tee $(GPU_OUT)/bench_gpt_cuda.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench gpt --device cuda --presets small,paper --compile \
	  2>&1 | tee $(GPU_OUT)/bench_gpt_cuda_compile.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench gpt --device cpu --presets small,paper --threads 2 \
	  2>&1 | tee $(GPU_OUT)/bench_gpt_cpu.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench precision --device cuda 2>&1 | tee $(GPU_OUT)/precision.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench train --device cuda --presets paper --train-steps 60 \
	  2>&1 | tee $(GPU_OUT)/train_cuda.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench train --device cuda --presets paper --train-steps 60 --compile \
	  2>&1 | tee $(GPU_OUT)/train_cuda_compile.txt
	$(GPU_ENV) $(GPU_PY) -m midget bench train --device cpu --presets small --train-steps 20 \
	  2>&1 | tee $(GPU_OUT)/train_cpu.txt

gpu-wheels: setup
	rm -rf .whl && $(PY) -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
	  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
	  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d .whl -c $(LOCK) \
	  aubio-ledfx soundfile soxr cffi pycparser

clean:
	rm -rf $(VENV) .venv-lock build *.egg-info
