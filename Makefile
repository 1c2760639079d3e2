# lawine: two commands on a fresh clone, `make play` and `make test`.
# Everything is installed into .venv (Python packages) and, where missing,
# from Debian (the Mesa/EGL libraries pyglet's headless mode needs).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SYSSTAMP := $(VENV)/.system-packages

# Debian packages for offscreen OpenGL (pyglet headless EGL on Mesa llvmpipe) and text.
# (fontconfig and freetype: pyglet's text, the HUD and the help overlay)
DEB_PACKAGES := libgomp1 libgl1 libglx-mesa0 libgl1-mesa-dri libegl1 libegl-mesa0 libgbm1 xvfb xauth \
                fonts-dejavu-core libfontconfig1 libfreetype6

.PHONY: play test bench lint install system-packages clean

install: $(STAMP)

$(SYSSTAMP):
	@# Debian's python3 makes no venv without python3-venv (ensurepip)
	@$(PYTHON) -c "import ensurepip, venv" 2>/dev/null || sh tools/install-system-packages.sh python3-venv
	@$(PYTHON) -m venv $(VENV)
	@sh tools/install-system-packages.sh $(DEB_PACKAGES)
	@touch $@

$(STAMP): pyproject.toml $(SYSSTAMP)
	$(PY) -m pip install --quiet --upgrade pip "setuptools>=77"
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $@

system-packages: $(SYSSTAMP)

play: $(STAMP)
	$(VENV)/bin/lawine play

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest

bench: $(STAMP)
	$(VENV)/bin/lawine bench all

lint: $(STAMP)
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) bench-out .pytest_cache .ruff_cache *.egg-info
