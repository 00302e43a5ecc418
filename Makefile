# The two set-up commands of the README: `make demo` and `make test`. Both are idempotent.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo demo-firmware test lint venv bench bench-transfer reproduce reproduce-transfer reproduce-hard clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first, pinned: the CPU build on this machine's disk, so no multi-GB CUDA build is pulled.
# reproduction/ is a distribution of its own (trackd-reproduction: `trackd reproduce`).
$(STAMP): $(BIN)/python pyproject.toml reproduction/pyproject.toml
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[learn,test]' -e ./reproduction
	touch $(STAMP)

venv: $(STAMP)

# LeRobot's own LeRobotDataset class loads `log export --format lerobot`'s output in
# tests/log/test_lerobot_loads.py. lerobot 0.4.4 pins torch<2.11, so it lives in a venv of its own,
# installed without its dependencies over the same CPU torch, with only what loading a dataset needs
# (docs/lerobot.md); its torchvision import is served by the test's stand-in.
LEROBOT_STAMP := .venv-lerobot/.installed
$(LEROBOT_STAMP):
	$(PYTHON) -m venv .venv-lerobot
	.venv-lerobot/bin/pip install --quiet torch==2.13.0
	.venv-lerobot/bin/pip install --quiet --no-deps lerobot==0.4.4
	.venv-lerobot/bin/pip install --quiet torch==2.13.0 'datasets>=4.0,<5' 'huggingface-hub>=0.34.2,<0.36' \
	    'accelerate>=1.10,<2' 'av>=15,<16' 'packaging>=24.2,<26' pyarrow==25.0.1 pillow
	touch $(LEROBOT_STAMP)

# The learned controllers shipped in trackd/data/policies/ drive the daemon on the simulator,
# through the serial protocol, over a course no demonstration used. To watch the scripted
# expert drive instead: $(BIN)/trackd run --config etc/trackd-sim.toml --demo
# `trackd run --demo` exits 1 when the course was not delivered: that is an outcome the summary
# reports, not a failure of the demo; any other status is.
demo: $(STAMP)
	$(BIN)/trackd run --config etc/trackd-sim-learned.toml --demo || [ $$? -eq 1 ]

# The same course and controllers through the real firmware on an emulated ATmega328P
# (firmware/rig/README.md): the rig runs in real time, the daemon talks to it over the serial link
# on its pty and is stopped when the course ends. Needs gcc-avr, avr-libc, gcc and libsimavr-dev.
# Status 1 (not delivered) is an outcome, as for `make demo`. It runs the BNO055 build
# (firmware/build/bno055/trackd-fw.elf), the IMU the shipped controllers were trained on; FIRMWARE_IMU=mpu6050
# for the paper's IMU, which they do not yet drive reliably (docs/firmware.md).
FIRMWARE_IMU ?= bno055
FIRMWARE_ELF = $(if $(filter mpu6050,$(FIRMWARE_IMU)),firmware/build/trackd-fw.elf,firmware/build/$(FIRMWARE_IMU)/trackd-fw.elf)
demo-firmware: $(STAMP)
	$(MAKE) -C firmware IMU=$(FIRMWARE_IMU)
	$(MAKE) -C firmware/rig
	@mkdir -p runs
	$(BIN)/trackd sim-mcu --firmware $(FIRMWARE_ELF) --course random:90001 --seed 90001 \
		--link runs/firmware-mcu --daemon etc/trackd-firmware-learned.toml || [ $$? -eq 1 ]

# ruff (pyflakes, import order) over the tree and mypy over the package, strict on core, runtime,
# the robot link (mcu), the simulated MCU and rig (sim/mcu), inference and bringup (pyproject.toml's
# [tool.ruff] and [tool.mypy]); .ci/run runs it before the tests.
lint: $(STAMP)
	$(BIN)/ruff check trackd plugins reproduction tests bench examples
	$(BIN)/mypy

# The firmware, rig, unit and browser tests need Debian packages: .ci/system-packages installs the
# missing ones when it may (root, or sudo without a password), or names the apt-get command.
test: $(STAMP) $(LEROBOT_STAMP)
	@bash .ci/system-packages
	$(BIN)/python -m pytest -q

# The paper end to end on the simulator (reduced model size; REPRODUCE_FLAGS=--paper-size for the full one),
# shipping the controllers to trackd/data/policies and the page to docs/results.md of this checkout.
reproduce: $(STAMP)
	$(BIN)/trackd reproduce --out runs/reproduce --ship trackd/data/policies --docs docs $(REPRODUCE_FLAGS)

# The paper's transfer-learning claim at 256 hidden units (trackd_reproduction.transfer_study): 27
# trainings in one worker process per core, about an hour on 2 cores. Rewrites only the transfer
# blocks of docs/results.md, and docs/results/transfer.json and transfer-256.png.
reproduce-transfer: $(STAMP)
	$(BIN)/trackd reproduce --transfer --out runs/reproduce-transfer --docs docs $(REPRODUCE_FLAGS)

# The shipped controllers beside the scripted expert at difficulties 0.5, 0.8 and 1.0, three seed
# sets of 40 courses each (trackd_reproduction.hard_courses): rewrites the hard-course block of
# docs/results.md and docs/results/hard-courses.json.
reproduce-hard: $(STAMP)
	$(BIN)/trackd reproduce --hard-courses --docs docs

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

# Transfer learning vs scratch by network size (64 and 256 units): about an hour on 2 cores.
bench-transfer: $(STAMP)
	$(BIN)/python bench/long_transfer_size.py $(BENCH_FLAGS)

clean:
	rm -rf $(VENV) .venv-lerobot build *.egg-info .pytest_cache
