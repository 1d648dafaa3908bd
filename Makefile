# pickcell: the two commands of the README, and their parts.
#   make demo   runs the main job on the embedded default (set-up first)
#   make test   runs every test, fmt and clippy (set-up first)
SHELL := /bin/bash
CARGO ?= cargo

.PHONY: setup demo test rust-test lint firmware-test

setup:
	bash scripts/setup.sh

demo: setup
	$(CARGO) run --release --quiet -- dry-run --cycles 3 --calibrate-motors --report report

lint:
	python3 scripts/check-layers.py
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --all-targets -- -D warnings
	$(CARGO) clippy --no-default-features --all-targets -- -D warnings

# AVR firmware: build (flash/RAM use printed), host C unit tests against
# tests/vectors/protocol.txt, and the simavr harness the Rust tests drive.
firmware-test:
	$(MAKE) -C firmware all test sim

# all tests with the simulator (the default), then the real-arm build
# (no `sim` feature) and the tests that run without the twin
rust-test:
	$(CARGO) test --all-targets
	$(CARGO) test --doc cell::gate
	$(CARGO) test --no-default-features --all-targets

test: setup lint firmware-test rust-test
	@echo "make test: all passed"
