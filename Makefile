# Every command of the project. Run from the repository root.
PY      ?= python3.11
VENV    ?= .venv
BIN     := $(VENV)/bin
PRESET  ?= cpu
DEMO_PRESET ?= quick
MESH    ?= ../shared/meshes/spot/spot.obj
OUT     ?=
MESHES  ?= $(sort $(wildcard ../shared/meshes/*/*.obj))
BATCH_OUT ?= results/batch-$(PRESET)
PYTEST_ARGS ?=
TEST_WORKERS ?= 2
DEMO_DIR := results/demo-mesh
ADDON_DIST ?= dist
# Blender's own extension tool (what `blender --command extension build` runs), shipped in the bpy wheel
BLENDER_EXT := $(firstword $(wildcard $(VENV)/lib/python3*/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py))

.DEFAULT_GOAL := help
.PHONY: help setup demo test test-fast abstract batch compare report bench bench-large gpu-check clean-cache blender-addon

## help: list the targets (the default goal)
help:
	@sed -n 's/^## \([^:]*\): */\1\t/p' $(firstword $(MAKEFILE_LIST)) | awk -F'\t' '{ printf "  %-12s %s\n", $$1, $$2 }'

## setup: system package for open3d + virtualenv with the pinned dependencies (pyproject.toml)
setup:
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0; fi
	@if ! command -v chromium >/dev/null 2>&1; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; fi
	@[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/python -c "import bpy, torch, open3d, pymeshlab, trimesh, luigi, fpsample, skimage, clip, lpips; print('setup ok: torch', torch.__version__, '| bpy', bpy.app.version_string)"

## demo: no mesh needed: build a procedural textured toy (results/demo-mesh/) and abstract it into results/demo/ [DEMO_PRESET=quick]
demo:
	$(BIN)/python -m pipeline.mesh.procedural demo $(DEMO_DIR)
	$(BIN)/wir3d abstract $(DEMO_DIR)/demo.obj --preset $(DEMO_PRESET) --out results/demo

## test: the whole suite, slow end-to-end tests included (what CI runs), a test file per core [TEST_WORKERS=2]
test:
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

## test-fast: unit tests only
test-fast:
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow" $(PYTEST_ARGS)

## blender-addon: the Blender add-on wir3d_blender/ as an extension zip, dist/wir3d_blender-<version>.zip [ADDON_DIST=dist] (install: Preferences > Get Extensions > Install from Disk)
blender-addon:
	@[ -n "$(BLENDER_EXT)" ] || { echo "blender-addon: no bpy in $(VENV) (make setup)" >&2; exit 2; }
	@mkdir -p $(ADDON_DIST)
	$(BIN)/python $(BLENDER_EXT) validate wir3d_blender
	$(BIN)/python $(BLENDER_EXT) build --source-dir wir3d_blender --output-dir $(ADDON_DIST)

## abstract: one mesh, e.g. make abstract MESH=path/to/mesh.obj PRESET=cpu [OUT=dir]
abstract:
	$(BIN)/wir3d abstract $(MESH) --preset $(PRESET) $(if $(OUT),--out $(OUT),)

## batch: every mesh under DATASET (any format; default ../shared/meshes) via the Batch task: make batch DATASET=dir PRESET=cpu WORKERS=2 [OUT=dir] [SET="k=v ..."] [SCHEDULER=host:port]
batch:
	$(BIN)/wir3d batch $(or $(DATASET),../shared/meshes) --preset $(PRESET) --workers $(or $(WORKERS),1) \
	  $(if $(OUT),--out $(OUT),) $(if $(SET),--set "$(SET)",) $(if $(SCHEDULER),--scheduler $(SCHEDULER),)

## compare: two batch folders side by side: make compare A=results/batch-x-cpu B=results/batch-x-3doodle [OUT=file.md|dir]
compare:
	@[ -n "$(A)" ] && [ -n "$(B)" ] || { echo "usage: make compare A=DIR B=DIR [OUT=file.md|dir]" >&2; exit 2; }
	$(BIN)/wir3d compare $(A) $(B) $(if $(OUT),--out $(OUT),)

## report: report.html of a result folder, or every report + index.html of a batch folder: make report DIR=results/spot
report:
	@[ -n "$(DIR)" ] || { echo "usage: make report DIR=<result or batch folder>" >&2; exit 2; }
	$(BIN)/wir3d report $(DIR)

## bench: speed benchmarks (tables on stdout, JSON in benchmarks/results/), with where one run's time goes (MESH, PRESET)
bench:
	$(BIN)/python -m benchmarks.raster
	$(BIN)/python -m benchmarks.losses
	$(BIN)/python -m benchmarks.deform
	$(BIN)/python -m benchmarks.stage_times $(MESH) --preset $(PRESET)

## bench-large: a scan-sized mesh (armadillo subdivided to 1.87 M faces) end to end with smoke and cpu: stage seconds, wall, peak memory (~15 min)
bench-large:
	$(BIN)/python -m benchmarks.large

## gpu-check: on a CUDA machine: the CUDA tests (tests/cuda) and the GPU benchmark (benchmarks/results/gpu.json), under 8 minutes
gpu-check:
	$(BIN)/python -m pytest -q tests/cuda $(PYTEST_ARGS)
	$(BIN)/python -m benchmarks.gpu

## clean-cache: remove the stage cache (cache/)
clean-cache:
	rm -rf cache
