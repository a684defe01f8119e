# fibercal: `make all` runs every stage on the digital twin, `make test` runs the tests.
# Both create .venv and install the project into it when it is missing or older than pyproject.toml
# or setup.py.
# Stage targets pass ARGS="key=value ..." through as Hydra overrides.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
ARGS ?=

.DEFAULT_GOAL := help

# rig/estimator/_native.c is compiled at install (setup.py): an edit to it reinstalls.
$(STAMP): pyproject.toml setup.py rig/estimator/_native.c
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

.PHONY: help
help: ## List the targets
	@awk 'BEGIN {FS = ":.*## "} /^[a-zA-Z_-]+:.*## / {printf "  \033[36m%-14s\033[0m %s\n", $$1, $$2}' $(MAKEFILE_LIST)
	@echo "  Pass Hydra overrides with ARGS=\"key=value ...\", e.g. make capture ARGS=\"rig.seed=3 session=s3\""

.PHONY: setup
setup: $(STAMP) ## Create .venv and install fibercal with its dev tools
	@echo "fibercal installed in $(VENV)"

.PHONY: all
all: $(STAMP) ## Run every stage on fresh twin sessions (capture -> ... -> export)
	$(PY) -m pipeline.run_all $(ARGS)

# The suite runs on TEST_WORKERS pytest-xdist workers, whole files per worker (module and session
# fixtures are built once per worker, not per test), handed out in collection order: files with
# slow tests first (tests/conftest.py); TEST_WORKERS=0 runs it in this process.
# Each worker's torch and BLAS get one thread unless the environment sets their counts, so the
# workers do not oversubscribe the cores; idle OpenMP threads sleep (OMP_WAIT_POLICY=PASSIVE)
# rather than spin on cores other work needs, when a count above one is set.
# The suite starts some sixty Python processes (workers, stages run as commands, their
# pools): bytecode is written (PYTHONDONTWRITEBYTECODE cleared; __pycache__ is ignored by git)
# so the project's modules and the tests' rewritten asserts compile once, not in every process.
# Three workers on two cores: about a tenth of the suite is tests that wait on a clock, a pty or
# an emulated device rather than compute (captures in real time, the live view), and a third
# worker computes while they wait. Every result is the same on any number of workers.
TEST_WORKERS ?= 3

.PHONY: test
test: $(STAMP) ## Run the test suite (slow tests included, hardware tests skipped)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=$${MKL_NUM_THREADS:-1} \
	OPENBLAS_NUM_THREADS=$${OPENBLAS_NUM_THREADS:-1} OMP_WAIT_POLICY=$${OMP_WAIT_POLICY:-PASSIVE} \
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(ARGS)

.PHONY: capture extract align train evaluate export
capture: $(STAMP) ## Record a session on a rig into data/raw/<session>.mcap
	$(PY) -m pipeline.capture $(ARGS)
extract: $(STAMP) ## Colour markers -> joint angles (data/interim/<session>/markers.parquet)
	$(PY) -m pipeline.extract $(ARGS)
align: $(STAMP) ## All clocks onto one timeline (data/processed/<session>.parquet)
	$(PY) -m pipeline.align $(ARGS)
train: $(STAMP) ## Fit Bayesian-regularised networks (outputs/<run>/)
	$(PY) -m pipeline.train $(ARGS)
evaluate: $(STAMP) ## Metrics, baselines and plots (reports/<run>/)
	$(PY) -m pipeline.evaluate $(ARGS)
export: $(STAMP) ## Versioned model artifacts (models/<target>/<version>/)
	$(PY) -m pipeline.export $(ARGS)

.PHONY: calibrate
calibrate: $(STAMP) ## Adapt the models to one session from its routine: ARGS="session=<name> labels=camera|none|touch"
	$(PY) -m pipeline.calibrate $(ARGS)

.PHONY: session
session: $(STAMP) ## A new mounting: routine -> calibrated bank (data/sessions/<name>/): ARGS="session=<name> labels=camera|none|touch [protocol=<p>]"
	$(PY) -m pipeline.session $(ARGS)

.PHONY: models
models: $(STAMP) ## List, show or compare model versions: ARGS="models.show=theta_total_deg/v2" | ARGS="models.compare=[theta_total_deg/v1,v2]"
	$(PY) -m pipeline.models $(ARGS)

.PHONY: results
results: $(STAMP) ## Every report's tables in one dated reports/results.md (a missing one: the target to run)
	$(PY) -m pipeline.results $(ARGS)

.PHONY: twin-report
twin-report: $(STAMP) ## Digital twin vs the thesis's relations: plots + table in reports/twin/
	$(PY) -m pipeline.twin_report $(ARGS)

.PHONY: markers-tune
markers-tune: $(STAMP) ## Marker masks + detections for one frame: ARGS="markers_tune.image=f.jpg|rec.mkv|s.mcap [markers_tune.frame=N] markers.tip.hue=[140,160]"
	$(PY) -m pipeline.extract.tune $(ARGS)

.PHONY: markers-grab
markers-grab: $(STAMP) ## One frame from the configured camera for markers-tune: ARGS="rig=hardware [markers_grab.out_path=f.jpg] [markers_grab.skip=30]"
	$(PY) -m pipeline.extract.grab $(ARGS)

# The smoke tests of the attached rig, on the settings a capture would use: make's ARGS (Hydra
# overrides of rig=hardware, e.g. the ports) reach the tests through FIBERCAL_RIG_OVERRIDES.
.PHONY: hardware-check
hardware-check: $(STAMP) ## Smoke tests on the attached rig: ARGS="rig.hardware.motor_port=/dev/fibercal-dxl ..."
	FIBERCAL_HARDWARE=1 FIBERCAL_RIG_OVERRIDES="$$ARGS" $(PY) -m pytest tests/rig/hardware -m hardware -n 0 -p no:cacheprovider -q

.PHONY: camera-intrinsics
camera-intrinsics: $(STAMP) ## A UVC camera's intrinsics from a printed chessboard: ARGS="[camera_intrinsics.source=<dir|video>]"
	$(PY) -m pipeline.camera_intrinsics rig=hardware rig.hardware.camera=uvc $(ARGS)

.PHONY: markers-photos
markers-photos: $(STAMP) ## Marker candidates on real photographs without markers (+ ARGS="markers_photos.images=[f.jpg]"): a table
	$(PY) -m pipeline.extract.photos $(ARGS)

.PHONY: control
control: $(STAMP) ## Run a controller closed-loop on the rig/twin: ARGS="controller=computed_torque" (reports/control/<name>/)
	$(PY) -m pipeline.control $(ARGS)

.PHONY: study-unseen
study-unseen: $(STAMP) ## How far a learned model gets below the geometry on unseen twin sessions
	$(PY) studies/unseen_session_floor.py $(ARGS)

.PHONY: study-replicates
study-replicates: $(STAMP) ## The unseen-session protocol on 6 groups of 4 twin sessions: RMSE ratio and coverage
	$(PY) studies/unseen_session_replicates.py $(ARGS)

.PHONY: study-new-session
study-new-session: $(STAMP) ## The shipped models on fresh twin sessions: uncalibrated, camera and camera-free routine
	$(PY) studies/new_session.py $(ARGS)

.PHONY: study-daily-path
study-daily-path: $(STAMP) ## make session on fresh twin mountings (every protocol): uncalibrated, none and camera banks against the truth
	$(PY) studies/daily_path.py $(ARGS)

.PHONY: study-session-model
study-session-model: $(STAMP) ## Richer session models than the curve, fitted on the routine (and on longer ones), against an in-session floor
	$(PY) studies/session_model_floor.py $(ARGS)

.PHONY: study-fibre
study-fibre: $(STAMP) ## Posture models with and without the intensity ratio, on fresh twin sessions
	$(PY) studies/fibre_ablation.py $(ARGS)

.PHONY: study-fibre-contact
study-fibre-contact: $(STAMP) ## The same with the press deflecting the finger (contact torque on), trained and scored so
	$(PY) studies/fibre_ablation.py --contact-torque $(ARGS)

.PHONY: study-routine-trust
study-routine-trust: $(STAMP) ## The session update trusting the routine more (its noise per bin scaled): RMSE and coverage on fresh mountings (reports/routine_trust/)
	$(PY) studies/routine_trust.py $(ARGS)

.PHONY: study-direction
study-direction: $(STAMP) ## How far the loading direction turns over the travel after a reversal: the training sessions' choice, fresh mountings (reports/direction_slip/)
	$(PY) studies/direction_slip.py $(ARGS)

.PHONY: study-mountings
study-mountings: $(STAMP) ## The daily path on fresh mountings after training on 4, 8 and 12 twin mountings (reports/training_mountings/)
	$(PY) studies/training_mountings.py $(ARGS)

.PHONY: study-touch
study-touch: $(STAMP) ## Calibration by touch on fresh twin mountings beside camera/none/uncalibrated, error vs touches (reports/touch/)
	$(PY) studies/touch_calibration.py $(ARGS)

.PHONY: study-hood-springs
study-hood-springs: $(STAMP) ## The finger's weight against the hood springs: postures, spread, flexor tension (reports/hood_springs/)
	$(PY) studies/hood_springs.py $(ARGS)

.PHONY: study-fig8
study-fig8: $(STAMP) ## Fig. 8's level on the twin's pad: the grasp runs with a stiffer pad and a weaker force slope (reports/fig8_level/)
	$(PY) studies/fig8_level.py $(ARGS)

.PHONY: study-recipe-labels
study-recipe-labels: $(STAMP) ## The thesis recipe against the camera labels' error: make all's one-session figure beside the twin report's (reports/recipe_labels/)
	$(PY) studies/recipe_labels.py $(ARGS)

.PHONY: study-present-load
study-present-load: $(STAMP) ## The shipped models on fresh sessions with a worse XL430 present load
	$(PY) studies/present_load_sensitivity.py $(ARGS)

.PHONY: bench
bench: $(STAMP) ## Run every benchmark in benchmarks/ (ratios against named baselines)
	@set -e; for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b; done

.PHONY: lint
lint: $(STAMP) ## ruff format check and lint
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .

.PHONY: format
format: $(STAMP) ## Apply ruff formatting and safe fixes
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

.PHONY: clean
clean: ## Remove generated data, outputs and reports (keeps .venv and models/)
	rm -rf data/raw/*.mcap data/interim/* data/processed/*.parquet data/routines data/sessions outputs multirun reports

.PHONY: tactile-tilt-fit
tactile-tilt-fit: $(STAMP) ## Tilt-sweep the tactile pad, fit f(theta) = p1 theta + p2, export models/tactile_tilt/v<N>/
	$(PY) -m pipeline.tactile.tilt_fit $(ARGS)

.PHONY: tactile-report
tactile-report: $(STAMP) ## Stick / pre-slip / slip classifier vs a derivative threshold on the twin: reports/tactile/
	$(PY) -m pipeline.tactile.report $(ARGS)

# The sensor-board firmware (docs/hardware.md): arduino-mk against Debian's arduino-core-avr,
# and the simavr harness that runs it for the firmware tests.
FW_BUILD := build/firmware
FW_ELF := $(FW_BUILD)/fibercal_board.elf
FW_HEX := $(FW_BUILD)/fibercal_board.hex
BOARD_PORT ?= /dev/ttyACM0

.PHONY: firmware
firmware: ## Build the board firmware (build/firmware/fibercal_board.elf + .hex) and its simavr harness
	$(MAKE) -C rig/firmware/fibercal_board OBJDIR=$(CURDIR)/$(FW_BUILD)
	$(MAKE) $(FW_BUILD)/board_sim

$(FW_BUILD)/board_sim: rig/firmware/sim/board_sim.c
	@mkdir -p $(FW_BUILD)
	gcc -O2 -Wall -Wextra -o $@ $< -lsimavr -lutil -lm

.PHONY: flash
flash: ## Print the avrdude command that flashes a real Uno on BOARD_PORT (does not run it)
	@test -f $(FW_HEX) || { echo "no $(FW_HEX): run make firmware first"; exit 1; }
	@echo "Flash an Arduino Uno (optiboot, 115200 baud) on $(BOARD_PORT) with:"
	@echo "  avrdude -p atmega328p -c arduino -P $(BOARD_PORT) -b 115200 -D -U flash:w:$(FW_HEX):i"
	@echo "(or: make -C rig/firmware/fibercal_board OBJDIR=$(CURDIR)/$(FW_BUILD) MONITOR_PORT=$(BOARD_PORT) upload)"

.PHONY: grasp-report
grasp-report: $(STAMP) ## Anti-slip grasping vs the thesis (Table 3, bottle): plots + table in reports/grasp/
	$(PY) -m pipeline.grasp_report $(ARGS)
