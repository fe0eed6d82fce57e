# dolfmb developer entry points.
#
#   make demo    set everything up, run the two-link flexible arm demo
#   make test    set everything up, run the test suite
#   make bench   set everything up, run the step-cost benchmark
#   make clean   remove build products and results/ (keeps .venv)
#   make distclean   also remove .venv
#   make constraints   re-resolve the pinned versions of constraints.txt (deliberately)
#
# .venv is created with the first Python >= 3.12 that .ci/find-python finds
# (set PYTHON=/path/to/python3 to choose one). Extra pytest arguments:
#   make test PYTEST_ARGS='-m slow'
# With a DOLFINx of your own (conda, Spack) instead of the wheel:
#   make test PYTHON=/path/to/that/python3 VENV_ARGS=--system-site-packages EXTRAS=viz,test CONSTRAINTS=
#
# The versions pip installs are pinned by constraints.txt (CONSTRAINTS= installs
# whatever pip resolves today), so that a test run is reproducible; 'make constraints'
# re-resolves them in a scratch venv and rewrites the file.

VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
EXTRAS  ?= wheel,viz,test
VENV_ARGS ?=
PYTEST_ARGS ?=
# pytest-xdist workers: the suite is mostly form builds and small serial solves, two
# processes use both cores (~4-5 min of pytest warm at b34f483 on a noisy machine); TEST_JOBS=0 runs in one process
TEST_JOBS ?= 2
CONSTRAINTS ?= constraints.txt

# Off-screen rendering without X: VTK through EGL, matplotlib through Agg.
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow
export PYVISTA_OFF_SCREEN ?= true
export MPLBACKEND ?= Agg
# One BLAS thread: the dense linear-model algebra is small, and on 2 cores threaded BLAS
# competes with PETSc and the other test process (measured 0.025 s -> 4.6 s for a truncation).
export OPENBLAS_NUM_THREADS ?= 1

# The venv's bin/ first, so that e.g. the mpirun of the mpich wheel is found.
RUN := PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VPY)

.PHONY: demo test bench clean distclean venv constraints

demo: $(STAMP)
	@mkdir -p results
	$(RUN) demos/two_link_arm.py

test: $(STAMP)
	$(RUN) -m pytest -q -n $(TEST_JOBS) $(PYTEST_ARGS)

bench: $(STAMP)
	@mkdir -p results
	$(RUN) benchmarks/step_cost.py

venv: $(STAMP)

$(VPY):
	@py="$$(PYTHON='$(PYTHON)' sh .ci/find-python)" || exit 1; \
	echo "creating $(VENV) with $$py"; \
	"$$py" -m venv $(VENV_ARGS) $(VENV)

$(STAMP): pyproject.toml $(CONSTRAINTS) | $(VPY)
	$(VPY) -m pip install $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[$(EXTRAS)]'
	@touch $@

constraints:
	@py="$$(PYTHON='$(PYTHON)' sh .ci/find-python)" || exit 1; \
	tmp="$$(mktemp -d)"; trap 'rm -rf "$$tmp"' EXIT; \
	"$$py" -m venv "$$tmp/venv" && \
	"$$tmp/venv/bin/pip" install -q '.[all]' && \
	{ sed -n '1,3p' constraints.txt; \
	  echo "# Last refreshed $$(date +%F) on $$("$$tmp/venv/bin/python" -V)."; \
	  "$$tmp/venv/bin/pip" freeze --exclude dolfmb; } > constraints.txt.new && \
	mv constraints.txt.new constraints.txt && echo "rewrote constraints.txt"

clean:
	rm -rf results build .pytest_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)

# --- peer benchmark against Exudyn (benchmarks/peer_exudyn.py) ---------------------------
#   make peer                        full run (~9 min), table + results/peer_exudyn.json
#   make peer PEER_ARGS=--quick      smoke run (~1 min)
# Exudyn is not a dependency of dolfmb: it goes into a venv of its own, .venv-peer (exudyn and
# numpy only, made with the interpreter .venv was made with; binary wheels for CPython
# 3.11-3.13). The script runs in .venv and starts the Exudyn runs with .venv-peer/bin/python.
# Remove it with rm -rf .venv-peer (it holds a .gitignore of its own).
PEER_VENV := .venv-peer
PEER_ARGS ?=

.PHONY: peer

peer: $(STAMP) $(PEER_VENV)/.installed
	@mkdir -p results
	$(RUN) benchmarks/peer_exudyn.py --exudyn-python $(PEER_VENV)/bin/python $(PEER_ARGS)

$(PEER_VENV)/.installed: | $(VPY)
	@py="$$($(VPY) -c 'import sys; print(sys._base_executable)')"; \
	echo "creating $(PEER_VENV) with $$py"; \
	"$$py" -m venv $(PEER_VENV) && echo '*' > $(PEER_VENV)/.gitignore && \
	$(PEER_VENV)/bin/python -m pip install -q 'exudyn>=1.13' numpy || { \
	  echo "make peer: could not install exudyn into $(PEER_VENV) (wheels exist for CPython 3.11-3.13;" \
	       "this is $$($$py --version 2>&1))" >&2; rm -rf $(PEER_VENV); exit 1; }
	@touch $@
