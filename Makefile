# Two commands do everything on a fresh Debian machine (as root):
#   make demo   set up if needed, then run the main job
#   make test   set up if needed, then run the whole test suite
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
APT_PKGS := libportaudio2 libegl1 libgl1 libgles2 libegl-mesa0 libgl1-mesa-dri xvfb xauth

.PHONY: setup demo test bench clean system default-model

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

$(STAMP): pyproject.toml | system
	@$(MAKE) --no-print-directory system
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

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
	  --steps 2000 --out $(DEFAULT_RUN)/vqvae
	OMP_NUM_THREADS=1 $(VENV)/bin/midget train gpt --vqvae $(DEFAULT_RUN)/vqvae --data $(DEFAULT_DATA) \
	  --seed 0 --steps 1000 --lookahead 0 --code-noise 0.15 --out $(DEFAULT_RUN)/gpt
	rm -rf midget/weights/default && cp -r $(DEFAULT_RUN)/gpt/bundle midget/weights/default
	$(VENV)/bin/python -c "from midget.bundle import load_bundle; load_bundle('default'); print('installed midget/weights/default')"

bench: setup
	$(VENV)/bin/midget bench all

clean:
	rm -rf $(VENV) build *.egg-info
