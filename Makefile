# Developer entry points. `make demo` and `make test` bootstrap everything they need.
PYTHON311 ?= python3.11
# The first python3.13 that runs: a pyenv shim on PATH may exist without its version selected.
PYTHON313 ?= $(shell for p in python3.13 $$HOME/.pyenv/versions/3.13*/bin/python3.13; do \
                 "$$p" -c '' 2>/dev/null && { command -v "$$p"; break; }; done)
VENV       := .venv
VENV_NP2   := .venv-np2
VENV_BPY5  := .venv-bpy5
VENV_BPY52 := .venv-bpy52

.PHONY: demo demo-cli test test-np1 test-np2 test-bpy5 test-bpy52 test-all extension bench clean

# A venv for one requirements file and interpreter; the repository root is importable as
# `plastic_deform` through a symlink farm + .pth file (the root *is* the extension package).
define make_venv
	$(if $(3),,$(error no Python for $(1): install it or set PYTHON311 / PYTHON313))
	rm -rf $(1)
	$(3) -m venv $(1)
	$(1)/bin/pip install --quiet --disable-pip-version-check -r $(2)
	mkdir -p $(1)/pkg
	ln -sfn $(CURDIR) $(1)/pkg/plastic_deform
	site=$$($(1)/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))') && \
	    echo "$(CURDIR)/$(1)/pkg" > "$$site/plastic_deform_root.pth"
	cp $(2) $(1)/.requirements
endef

$(VENV)/.requirements: requirements/py311-np1.txt
	$(call make_venv,$(VENV),$<,$(PYTHON311))

$(VENV_NP2)/.requirements: requirements/py311-np2.txt
	$(call make_venv,$(VENV_NP2),$<,$(PYTHON311))

$(VENV_BPY5)/.requirements: requirements/py311-bpy5.txt
	$(call make_venv,$(VENV_BPY5),$<,$(PYTHON311))

$(VENV_BPY52)/.requirements: requirements/py313-bpy52.txt
	$(call make_venv,$(VENV_BPY52),$<,$(PYTHON313))

# The demo in Blender (bpy module): grow the bunny through the add-on's operators, save
# out/demo.blend (shape key "Plastic Deform") and render out/demo.png (before | after).
demo: $(VENV)/.requirements
	$(VENV)/bin/python tools/demo.py --out out

# The same solve with the command line only (no Blender).
demo-cli: $(VENV)/.requirements
	mkdir -p out
	$(VENV)/bin/python -m plastic_deform.solver solve \
	    tools/demo/bunny.off tools/demo/bunny_grow.json \
	    -o out/demo.obj --report out/demo_report.json

test: test-np1 test-np2 test-bpy5 test-bpy52

# `make test` already builds, validates and installs the linux-x64 zip (tests/package, ~5 s with
# cached wheels); test-all also builds and validates the zips of all four platforms.
test-all: test extension

# The add-on and package tests again under the newest Blender module for Python 3.11 (bpy 5.0).
test-bpy5: $(VENV_BPY5)/.requirements
	$(VENV_BPY5)/bin/python -m pytest -q tests/blender tests/package

# One installable zip per platform in dist/ (wheels cached in wheels/), validated.
extension: $(VENV)/.requirements
	$(VENV)/bin/python tools/build_extension.py --out dist

# Solver paths (solver/backend.py): auto = libigl topology + CHOLMOD (SuperLU without cvxopt);
# igl = libigl throughout; python = numpy + scipy only. The solver tests run on auto (numpy 1.26)
# and on each product path in two environments: igl on numpy 1.26 and 2.5, python on numpy 2.3 and
# 2.5. The long paper cases run once per product path, to keep CI short: igl on numpy 1.26, python
# on numpy 2.5 (test-bpy52).
NO_PAPER := --ignore=tests/solver/test_paper_cases.py

test-np1: $(VENV)/.requirements
	$(VENV)/bin/python -m pytest -q tests $(NO_PAPER)
	PLASTIC_DEFORM_BACKEND=igl $(VENV)/bin/python -m pytest -q tests/solver

test-np2: $(VENV_NP2)/.requirements
	PLASTIC_DEFORM_BACKEND=python $(VENV_NP2)/bin/python -m pytest -q tests/solver $(NO_PAPER)

# Blender 5.2 LTS (Python 3.13, its numpy 2.5): the solver on both product paths, then the add-on
# and package tests (the zip installs its cp313 wheels there).
test-bpy52: $(VENV_BPY52)/.requirements
	PLASTIC_DEFORM_BACKEND=python $(VENV_BPY52)/bin/python -m pytest -q tests/solver
	PLASTIC_DEFORM_BACKEND=igl $(VENV_BPY52)/bin/python -m pytest -q tests/solver $(NO_PAPER)
	$(VENV_BPY52)/bin/python -m pytest -q tests/blender tests/package

# Every case, ours + the peers (needs requirements/bench.txt), then the dH histograms and the
# side-by-side renders (bench/results/plots/, bench/results/renders/). The timeout is per case and
# method: the elastic shell's two variants on the plane take about 58 min together.
bench: $(VENV)/.requirements
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements/bench.txt
	$(VENV)/bin/python bench/run.py --save-vertices --timeout 5400
	$(VENV)/bin/python bench/plots.py
	$(VENV)/bin/python bench/render.py

clean:
	rm -rf $(VENV) $(VENV_NP2) $(VENV_BPY5) $(VENV_BPY52) out build dist
