# magvla: `make demo` and `make test` work on a fresh machine (they create .venv with Python 3.12 if missing).
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
INSTALL_LOG := $(VENV)/install.log
# python3.12 from PATH, else the usual pyenv / system locations
PY312 := $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do \
	if $$p -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then echo $$p; break; fi; done)
DEMO_OUT ?= demo

.PHONY: install browser test lint typecheck unit demo bench clean

install: $(STAMP)

PLUGINS := plugins/lerobot_robot_magvla plugins/lerobot_teleoperator_magvla plugins/lerobot_env_magvla plugins/lerobot_policy_magvla

$(STAMP): pyproject.toml $(addsuffix /pyproject.toml,$(PLUGINS))
	@if [ ! -x $(BIN)/python ]; then \
		if [ -z "$(PY312)" ]; then echo "magvla needs Python 3.12: install python3.12 and retry" >&2; exit 1; fi; \
		echo "creating $(VENV) with $(PY312)"; $(PY312) -m venv $(VENV); fi
	@echo "installing magvla[dev] and the LeRobot plugins ($(notdir $(PLUGINS))) into $(VENV): a few minutes"
	@echo "  (pip's own output goes to $(INSTALL_LOG))"
	@{ $(BIN)/python -m pip install --upgrade pip && \
	   $(BIN)/python -m pip install -e '.[dev]' $(addprefix -e ,$(PLUGINS)); } > $(INSTALL_LOG) 2>&1 || \
	 { echo "make install: pip failed; the end of $(INSTALL_LOG):" >&2; tail -n 40 $(INSTALL_LOG) >&2; exit 1; }
	@$(BIN)/python -c "import importlib.metadata as m; \
	print('installed:', ', '.join(f'{d} {m.version(d)}' for d in ('magvla', 'lerobot', 'torch', 'transformers', 'sensapex', 'pyOpenHaptics')))"
	@touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

# the realtime tests (a recorder's or a rollout's wall-clock bounds, e.g. a kill loses <= 0.25 s) run after the rest,
# sharing its seeded sessions and runs (MAGVLA_TEST_COMPUTED): beside two busy workers their processes starved for up
# to 0.9 s (then, every worker that had encoded AV1 ran at real-time priority: magvla_data/scheduling.py). They run
# two at a time (they mostly wait on the wall clock), the closed-loop tests over the simulator bridge in two
# xdist_groups (the recorder's, the policy's: one of each at a time; 45 -> 37 s), the lighter ones between them.
# Both runs keep their folders under one temp folder of their own (--basetemp), which pytest's clean-up of its older
# runs never touches (another pytest run on the machine between the two deleted the sessions the realtime tests were
# given); the folder goes when make unit ends. The realtime run collects only the files that hold realtime tests (collecting all took 12 s);
# tests/test_layout.py checks that every realtime test is in one of these. The rest run in three workers on the
# two cores: a dozen of them wait on the wall clock (LeRobot's loops, real-time recordings, a dagger's keys), and a
# third worker uses the core a waiting one leaves idle (2026-12-25, one fresh clone, this machine: 456 s with two, 399 s
# with three, the same CPU-seconds; each worker keeps one compute thread, tests/conftest.py)
PARALLEL_WORKERS ?= 3
REALTIME_FILES = $(shell grep -rl --include='test_*.py' 'mark\.realtime' tests)
unit: $(STAMP)
	@shared=$$(mktemp -d); trap 'rm -rf "$$shared"' EXIT; export MAGVLA_TEST_COMPUTED=$$shared/computed; \
	 set -x; $(BIN)/python -m pytest -n $(PARALLEL_WORKERS) --dist worksteal -q --durations=15 -m "not realtime" \
	   --basetemp="$$shared/parallel"; rc=$$?; \
	 $(BIN)/python -m pytest -n 2 --dist loadgroup -q --durations=5 -m realtime --basetemp="$$shared/realtime" \
	   $(REALTIME_FILES) || rc=1; exit $$rc

# the review page's browser test drives Debian's Chromium (no browser download): installed here when missing, where
# apt-get can (root on Debian, as in CI); elsewhere the test is skipped, and says so
CHROMIUM ?= /usr/bin/chromium
browser: $(STAMP)
	@if [ -x $(CHROMIUM) ]; then :; \
	 elif command -v apt-get > /dev/null && [ "$$(id -u)" = 0 ]; then \
	   echo "installing Debian's chromium for the review page's browser test (apt-get; its output goes to $(VENV)/apt.log)"; \
	   { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium; } \
	     > $(VENV)/apt.log 2>&1 || { echo "make browser: apt-get failed; the end of $(VENV)/apt.log:" >&2; \
	     tail -n 20 $(VENV)/apt.log >&2; exit 1; }; \
	 else echo "no $(CHROMIUM): the review page's browser test will be skipped (apt-get install chromium runs it)"; fi

test: $(STAMP) browser
	@start=$$(date +%s); $(MAKE) --no-print-directory lint typecheck unit; rc=$$?; \
	 echo "make test: $$(( $$(date +%s) - start )) s wall (lint, typecheck, unit); exit $$rc"; exit $$rc

demo: $(STAMP)
	$(BIN)/magvla demo --out $(DEMO_OUT) --overwrite

bench: $(STAMP)
	$(BIN)/python benchmarks/sim_speed.py

clean:
	rm -rf $(DEMO_OUT) .pytest_cache .mypy_cache .ruff_cache
