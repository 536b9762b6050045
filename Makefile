# gimbalgen: `make run` (install, regenerate, build, simulate the paper scenario, benchmark, write
# the reports and docs/results.md) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out/paper
# the shipped gimbals besides the paper's, simulated by `make run` on their own shots
OTHER_GIMBALS := handheld_prt underslung
APT_PACKAGES := gcc make gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi
# for tests that skip without them (and fail under CI=true): clang with its sanitizer runtime,
# the emulated board, memcheck
APT_OPTIONAL := clang libclang-rt-dev qemu-system-arm valgrind newlib-source

.PHONY: deps install run test bench generate check firmware hil fuzz clean

# System packages (Debian): the host C compiler and the Cortex-M4F cross toolchain; as root the
# optional test tools too.
deps:
	@if ! command -v arm-none-eabi-gcc >/dev/null || ! command -v cc >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $(APT_PACKAGES); \
	  else echo "please install: $(APT_PACKAGES)"; exit 1; fi; \
	fi
	@if ! command -v clang >/dev/null || ! command -v qemu-system-arm >/dev/null \
	    || ! command -v valgrind >/dev/null || ! dpkg -s newlib-source >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $(APT_OPTIONAL); \
	  else echo "note: tests needing $(APT_OPTIONAL) will be skipped"; fi; \
	fi

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

install: deps $(BIN)/.installed

run: install
	$(BIN)/gimbalgen generate
	$(MAKE) -s -C firmware_c all
	$(BIN)/gimbalgen simulate --scenario paper --estimator mekf --seeds 8 --offline-seeds 32 \
	  --out $(OUT)
	$(BIN)/gimbalgen simulate --scenario paper --estimator mekf --rotational-ff 0 \
	  --variant proposed --no-integration-check --out $(OUT)/paper_ff
	$(BIN)/gimbalgen simulate --scenario paper --controller c-float --variant proposed \
	  --no-integration-check --out $(OUT)/sil-c-float
	for g in $(OTHER_GIMBALS); do \
	  $(BIN)/gimbalgen simulate --params gimbalgen/data/$$g.toml --estimator mekf --seeds 8 \
	    --no-plots --out $(OUT)/$$g || exit 1; done
	$(BIN)/gimbalgen bench --out $(OUT)/bench.json
	$(BIN)/python -m gimbalgen.studies.faults --out out/faults/report.md
	$(BIN)/python -m gimbalgen.studies.still --out out/still/report.md
	$(BIN)/python -m gimbalgen.studies.identification --out out/identification/report.md
	$(BIN)/python -m gimbalgen.studies.follow_sil --out out/follow/report.md \
	  --figure docs/figures/follow_modes.png --link-base docs
	$(BIN)/python -m gimbalgen.studies.mavlink_sil --out out/mavlink/report.md
	@mkdir -p out/accuracy
	$(BIN)/gimbalgen accuracy --draws 300 > out/accuracy/float.txt
	$(BIN)/gimbalgen accuracy --draws 30 --real double > out/accuracy/double.txt
	@{ echo '```'; cat out/accuracy/float.txt out/accuracy/double.txt; echo '```'; } \
	  > out/accuracy/report.md
	$(MAKE) -s hil
	$(MAKE) -s fuzz
	@mkdir -p out/kills
	$(BIN)/python -m pytest -q -s -n 0 -p no:cacheprovider tests/test_generate_atomic.py \
	  -k "killed or write_phase" | grep "kills by phase" > out/kills/phases.txt
	@{ echo '`tests/test_generate_atomic.py`: `generate` killed (SIGKILL) at seeded random instants;'\
	  'after each kill every precision folder is one complete version, old or new.'; echo;\
	  echo '```'; cat out/kills/phases.txt; echo '```'; } > out/kills/report.md
	$(BIN)/gimbalgen results --out docs/results.md \
	  --run "Paper scenario, everything real (\`make run\`: simulate --estimator mekf --seeds 8 --offline-seeds 32)=$(OUT)" \
	  --run "The published law with everything real (simulate --estimator mekf --rotational-ff 0)=$(OUT)/paper_ff" \
	  --run "The generated float C in the loop (simulate --controller c-float)=$(OUT)/sil-c-float" \
	  --run "Pan-roll-tilt handheld, 3.8 kg camera, its own shot, everything real (simulate --params gimbalgen/data/handheld_prt.toml --estimator mekf --seeds 8)=$(OUT)/handheld_prt" \
	  --run "Underslung drone gimbal, 2.4 kg camera, its own shot, everything real (simulate --params gimbalgen/data/underslung.toml --estimator mekf --seeds 8)=$(OUT)/underslung" \
	  --bench $(OUT)/bench.json \
	  --text "The generated controller against the reference over many draws (\`gimbalgen accuracy\`)=out/accuracy/report.md" \
	  --text "The firmware on an emulated STM32F405 (\`make hil\`)=out/hil/report.md" \
	  --text "Sensor faults in the closed loop (python -m gimbalgen.studies.faults)=out/faults/report.md" \
	  --text "The power-up's gyro calibration (python -m gimbalgen.studies.still)=out/still/report.md" \
	  --text "Identifying the camera (python -m gimbalgen.studies.identification)=out/identification/report.md" \
	  --text "The set-point generator in the closed loop (python -m gimbalgen.studies.follow_sil)=out/follow/report.md" \
	  --text "A MAVLink stream in the closed loop (python -m gimbalgen.studies.mavlink_sil)=out/mavlink/report.md" \
	  --text "Sanitizer fuzzing of the generated C (\`make fuzz\`)=out/fuzz/report.md" \
	  --text "Generation killed at random instants=out/kills/report.md"
	@echo "report: $(OUT)/report.md; results: docs/results.md"

test: install
	$(BIN)/python -m pytest -q

generate: install
	$(BIN)/gimbalgen generate

check: install
	$(BIN)/gimbalgen generate --check

firmware: install
	$(MAKE) -C firmware_c all

# The firmware on an emulated STM32F405 (QEMU -M netduinoplus2; Debian: qemu-system-arm): the
# unmodified image's tick rate, the replay test image against the host float build, instructions
# per tick. Writes out/hil/summary.json and report.md.
hil: install
	@command -v qemu-system-arm >/dev/null || { echo "please install qemu-system-arm"; exit 1; }
	$(MAKE) -s -C firmware_c hil
	$(BIN)/python -m tests.hil

# Sanitizer fuzzing (tests/fuzz/README.md): 10^6 controller calls and 2 10^5 ticks per seed,
# precision and compiler under ASan+UBSan (8 seeds), valgrind memcheck, and the broken copies of
# gimbal.c the harness must catch. Writes out/fuzz/report.md.
fuzz: install
	$(BIN)/python tests/fuzz/run.py --seed 20170612,1,2,3,4,5,6,7 --calls 1000000 --ticks 200000 \
	  --valgrind --mutants \
	  --report out/fuzz/report.md

bench: install
	$(BIN)/gimbalgen bench

clean:
	rm -rf out build .pytest_cache firmware_c/build
