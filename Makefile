# Every command of the project. Run from the repository root.
PY      ?= python3.11
VENV    ?= .venv
BIN     := $(VENV)/bin
PRESET  ?= cpu
MESH    ?= ../shared/meshes/spot/spot.obj
OUT     ?=
MESHES  ?= $(sort $(wildcard ../shared/meshes/*/*.obj))
BATCH_OUT ?= results/batch-$(PRESET)
PYTEST_ARGS ?=

.PHONY: setup test test-fast abstract batch bench clean-cache

## setup: system package for open3d + virtualenv with the pinned dependencies (pyproject.toml)
setup:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; fi
	@[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/python -c "import bpy, torch, open3d, pymeshlab, trimesh, luigi, fpsample, skimage, clip, lpips; print('setup ok: torch', torch.__version__, '| bpy', bpy.app.version_string)"

## test: the whole suite, slow end-to-end tests included (what CI runs)
test:
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

## test-fast: unit tests only
test-fast:
	$(BIN)/python -m pytest -q -m "not slow" $(PYTEST_ARGS)

## abstract: one mesh, e.g. make abstract MESH=path/to/mesh.obj PRESET=cpu [OUT=dir]
abstract:
	$(BIN)/luigi --module tasks Abstract --mesh $(MESH) --preset $(PRESET) $(if $(OUT),--out $(OUT),)

## batch: every mesh in MESHES (default: the shared benchmark set); failures are listed, the rest go on
batch:
	@mkdir -p $(BATCH_OUT); failed=""; \
	for m in $(MESHES); do \
	  n=$$(basename $$m .obj); echo "== $$n"; \
	  $(BIN)/luigi --module tasks Abstract --mesh $$m --preset $(PRESET) --out $(BATCH_OUT)/$$n || failed="$$failed $$n"; \
	done; \
	$(BIN)/python -m benchmarks.summarize $(BATCH_OUT); \
	if [ -n "$$failed" ]; then echo "failed:$$failed"; exit 1; fi

## bench: speed benchmarks (tables on stdout, JSON in benchmarks/results/)
bench:
	$(BIN)/python -m benchmarks.raster
	$(BIN)/python -m benchmarks.losses

clean-cache:
	rm -rf cache
