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

.PHONY: setup demo test bench clean system lock default-model ballroom-model gpu-check gpu-wheels gpu-site \
	gpu-train gpu-fetch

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
# The recipe's settings (both stages), shared with gpu-train.
DEFAULT_DATA := synthetic:600x32
DEFAULT_RUN := runs/default
VQ_RECIPE := --preset small --seed 0 --pose rotations --contact-weight 1 --timing-weight 3
GPT_RECIPE := --seed 0 --lookahead 0 --code-noise 0.15 --beat-input --beat-tracker pll
GUIDE_INFO = from midget.bundle import update_info; update_info('$(1)', guide_jerk=1.5)
default-model: setup
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train vqvae $(VQ_RECIPE) --data $(DEFAULT_DATA) --steps 2000 \
	  --out $(DEFAULT_RUN)/vqvae
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train gpt $(GPT_RECIPE) --vqvae $(DEFAULT_RUN)/vqvae --data $(DEFAULT_DATA) \
	  --steps 1000 --out $(DEFAULT_RUN)/gpt
	rm -rf midget/weights/default && cp -r $(DEFAULT_RUN)/gpt/bundle midget/weights/default
	$(VENV)/bin/python -c "$(call GUIDE_INFO,midget/weights/default)"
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
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train gpt $(GPT_RECIPE) --styles --vqvae $(BALLROOM_RUN)/vqvae \
	  --data aistpp:$(BALLROOM_RUN)/corpus --steps 1000 --out $(BALLROOM_RUN)/gpt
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
gpu-site:
	@mkdir -p $(GPU_OUT)
	@if ls .whl/*.whl >/dev/null 2>&1 && [ ! -d /tmp/midget-site ]; then $(GPU_PY) -m pip install -q --no-index \
	  --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/midget-site .whl/*.whl; fi

gpu-check: gpu-site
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

# The default recipe trained on a CUDA machine (no network needed there; wheels as for
# gpu-check): the synthetic corpus made there in all its cores (the bytes of synthetic:600x32),
# both stages for GPU_VQ_STEPS / GPU_GPT_STEPS (10x the CPU budget) or until GPU_VQ_MIN /
# GPU_GPT_MIN minutes of steps have passed (--time-limit), then into $(GPU_OUT)/: the bundle's
# bundle.json and its weights in parts under 16 MiB, both stages' logs and metrics.jsonl.
# Here, `make gpu-fetch GPU_FROM=DIR` joins the parts into runs/gpu/bundle and checks the
# weights' SHA-256 against bundle.json. GPU_TRAIN_FLAGS adds flags to both stages (--compile);
# GPU_RESUME=--resume continues both stages in a later call on the same (warm) machine;
# GPU_DEVICE=cpu tries the whole target on a machine without one.
GPU_RUN ?= /tmp/midget-gpu
GPU_VQ_STEPS ?= 20000
GPU_GPT_STEPS ?= 10000
GPU_VQ_MIN ?= 2.5
GPU_GPT_MIN ?= 4
GPU_TRAIN_FLAGS ?=
GPU_DEVICE ?= cuda
GPU_RESUME ?=
GPU_CORES = $$(nproc)
gpu-train: gpu-site
	-nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > $(GPU_OUT)/train_vqvae.txt 2>&1
	[ -f $(GPU_RUN)/synth600/splits/crossmodal_train.txt ] || { set -o pipefail; $(GPU_ENV) $(GPU_PY) -m midget data \
	  synth --out $(GPU_RUN)/synth600 --count 600 --seconds 32 --seed 0 --quiet --workers $(GPU_CORES) 2>&1 \
	  | tee -a $(GPU_OUT)/train_vqvae.txt; }
	set -o pipefail; $(GPU_ENV) $(GPU_PY) -m midget train vqvae $(VQ_RECIPE) --data aistpp:$(GPU_RUN)/synth600 \
	  --device $(GPU_DEVICE) --steps $(GPU_VQ_STEPS) --time-limit $(GPU_VQ_MIN) --no-progress $(GPU_TRAIN_FLAGS) \
	  $(GPU_RESUME) --out $(GPU_RUN)/vqvae 2>&1 | tee -a $(GPU_OUT)/train_vqvae.txt
	set -o pipefail; $(GPU_ENV) $(GPU_PY) -m midget train gpt $(GPT_RECIPE) --vqvae $(GPU_RUN)/vqvae \
	  --data aistpp:$(GPU_RUN)/synth600 --device $(GPU_DEVICE) --steps $(GPU_GPT_STEPS) --time-limit $(GPU_GPT_MIN) \
	  --workers $(GPU_CORES) --no-progress $(GPU_TRAIN_FLAGS) $(GPU_RESUME) --out $(GPU_RUN)/gpt 2>&1 | tee $(GPU_OUT)/train_gpt.txt
	cp $(GPU_RUN)/gpt/bundle/bundle.json $(GPU_OUT)/
	split -b 15M -d -a 1 $(GPU_RUN)/gpt/bundle/model.safetensors $(GPU_OUT)/model.safetensors.part
	cp $(GPU_RUN)/vqvae/metrics.jsonl $(GPU_OUT)/vqvae_metrics.jsonl
	cp $(GPU_RUN)/gpt/metrics.jsonl $(GPU_OUT)/gpt_metrics.jsonl
	ls -l $(GPU_OUT)

GPU_FROM ?= gpu-check
GPU_BUNDLE := runs/gpu/bundle
gpu-fetch: setup
	rm -rf $(GPU_BUNDLE) && mkdir -p $(GPU_BUNDLE)
	cp $(GPU_FROM)/bundle.json $(GPU_BUNDLE)/
	cat $(GPU_FROM)/model.safetensors.part? > $(GPU_BUNDLE)/model.safetensors
	@cd $(GPU_BUNDLE) && $(CURDIR)/$(PY) -c "import json; print(json.load(open('bundle.json'))['sha256'], \
	  'model.safetensors')" | sed 's/ /  /' | sha256sum -c
	$(PY) -c "$(call GUIDE_INFO,$(GPU_BUNDLE))"
	$(PY) -c "from midget.bundle import load_bundle; print('$(GPU_BUNDLE):', load_bundle('$(GPU_BUNDLE)').info['steps'], 'stage-2 steps')"

gpu-wheels: setup
	rm -rf .whl && $(PY) -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
	  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
	  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d .whl -c $(LOCK) \
	  aubio-ledfx soundfile soxr cffi pycparser

clean:
	rm -rf $(VENV) .venv-lock build *.egg-info
