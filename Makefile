# contarm: `make setup`, `make demo`, `make test`, `make bench`. See README.md.
SHELL := /bin/bash
.DEFAULT_GOAL := help
RUN := scripts/with_env.sh

.PHONY: help setup demo report test test-unit test-topic bench lock clean

help:
	@echo "make setup   install pinned dependencies into .venv and build src/ into install/"
	@echo "make demo    set up if needed, then the main job: a circle, the obstacle case and a load in lockstep, then the clock-pace goals (runs/)"
	@echo "make report  set up if needed, then the paper's results through the graph (runs/report-*/; STEPS=data,models,...)"
	@echo "make test    set up if needed, then run every test (unit and topic-level)"
	@echo "make bench   set up if needed, then run the benchmarks (JSON in bench/results/)"
	@echo "make clean   remove build/, install/, log/ (keeps .venv)"

setup:
	@scripts/setup.sh

demo: setup
	@$(RUN) contarm demo $(DEMO_ARGS)

report: setup
	@$(RUN) contarm report --steps $(or $(STEPS),all) $(REPORT_ARGS)

test: setup
	@$(RUN) scripts/run_tests.sh $(PYTEST_ARGS)

test-unit: setup
	@$(RUN) python -m pytest -m "not topic" $(PYTEST_ARGS)

test-topic: setup
	@$(RUN) python -m pytest -m topic $(PYTEST_ARGS)

bench: setup
	@$(RUN) python bench/run.py $(BENCH_ARGS)

# Re-resolve requirements.in into the pinned requirements.txt (needs network).
lock:
	@scripts/lock.sh

clean:
	rm -rf build install log .colcon
