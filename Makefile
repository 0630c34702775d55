# Every target installs the project into .venv from the lock file on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.bench-installed
EXTRAS_STAMP := $(VENV)/.extras-installed
ADAPTER_TESTS := tests/test_compat.py tests/test_compat_pettingzoo.py tests/test_compat_jaxmarl.py

.PHONY: install test test-all lint sweep quick figures bench clean difficulty study study-pilot
.PHONY: bench-install extras test-adapters

install: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

# The optional extras of carryjax/compat/ (PettingZoo, JaxMARL, Gymnasium, gymnax) go into
# the same .venv: they pin nothing that conflicts with requirements.lock.
extras: $(EXTRAS_STAMP)

$(EXTRAS_STAMP): $(STAMP) requirements-extras.lock
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock -r requirements-extras.lock
	touch $(EXTRAS_STAMP)

# The fast tier: every test but the slow end-to-end ones (marked `slow`). Without the
# extras installed, the adapter tests skip. A cold run is mostly compiling small programs,
# which one process does on little more than one core, so the test files are spread over
# TEST_WORKERS processes (pytest-xdist), a file's tests in one, its fixtures built once.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

# The whole suite, the slow end-to-end tests and the adapter tests (extras) included,
# spread over processes as the fast tier is.
test-all: $(EXTRAS_STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# The adapters against the third-party checks (PettingZoo's parallel_api_test, Gymnasium's
# check_env, JaxMARL's wrappers), each test named as it passes.
test-adapters: $(EXTRAS_STAMP)
	$(BIN)/python -m pytest -v $(ADAPTER_TESTS)

# ruff, and the layers (pyproject.toml's import-linter contracts: no module imports a layer
# above its own).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# The pilot and the confirmation: the paper grid (seeds 0-9) and the replication grid
# (10-19), the pilot from which sweeps/plan.toml was written, then the confirmation grid
# (sweeps/confirmation.toml: 50 seeds per arm from 1000 on, run under that plan, its
# SHA-256 in runs/confirmation/sweep.json), then the figures and REPORT.md: the
# confirmation's verdicts under the plan first, the pilot's tables after, exploratory.
# No benchmark runs: each sweep prints its wall time, steps and cores' busy share, and
# sweep.json keeps each program's steps, compile and run seconds. Its utilisation comes
# afterwards, from a full rate of the same CPU: `python -m carryjax bench --rate`
# measures one (about 45 s on 2 cores, into runs/rate.json), then `python -m carryjax
# bench --utilisation runs/paper --rate runs/rate.json` prints it.
# The figures are `make figures`' (a sub-make, so that it sees the runs this recipe made):
# an agents or difficulty sweep already in runs/ keeps its section in REPORT.md. The last
# two lines say how many of the paper grid's and the confirmation grid's arrays match the
# digests in sweeps/paper.sha256 and sweeps/confirmation.sha256 (recorded on a 2-core AMD
# EPYC with AVX-512; another CPU model gives other bits).
# To write the plan anew from the pilot (before a new confirmation grid is run):
# `python -m carryjax plan runs/paper runs/replication`.
sweep: $(STAMP)
	$(BIN)/python -m carryjax sweep sweeps/paper.toml
	$(BIN)/python -m carryjax sweep sweeps/replication.toml
	$(BIN)/python -m carryjax sweep sweeps/confirmation.toml
	$(MAKE) --no-print-directory figures
	@$(BIN)/python -m carryjax digests runs/paper --check sweeps/paper.sha256
	@$(BIN)/python -m carryjax digests runs/confirmation --check sweeps/confirmation.sha256

quick: $(STAMP)
	$(BIN)/python -m carryjax sweep sweeps/quick.toml
	$(BIN)/python -m carryjax figures runs/quick --out runs/quick/figures

figures: $(STAMP)
	$(BIN)/python -m carryjax figures runs/paper \
		$(if $(wildcard runs/replication/sweep.json),--replication runs/replication) \
		$(if $(wildcard runs/confirmation/sweep.json),--confirmation runs/confirmation --plan sweeps/plan.toml) \
		$(if $(wildcard runs/agents/sweep.json),--agents runs/agents) \
		$(if $(wildcard runs/difficulty/sweep.json),--difficulty runs/difficulty) \
		$(if $(wildcard runs/study/sweep.json),--study runs/study --study-plan sweeps/study_plan.toml)

# The difficulty study (sweeps/difficulty.toml, at most 30 minutes on 2 cores; not part of
# `make sweep`), then its page and figures in figures/ (DIFFICULTY.md, fig_difficulty_*),
# its section put into figures/REPORT.md in place (`make figures` writes it there too).
difficulty: $(STAMP)
	$(BIN)/python -m carryjax sweep sweeps/difficulty.toml
	$(BIN)/python -m carryjax report difficulty runs/difficulty \
		$(if $(wildcard figures/REPORT.md),--report figures/REPORT.md)

# The studies (not part of `make sweep`; at most 30 minutes on 2 cores): difficulty x
# method, the Sec. V-C regime and the agents, on the confirmation's 50 fresh seeds
# (sweeps/study.toml) under the frozen plan (sweeps/study_plan.toml, committed before it
# ran), then figures/STUDY.md with fig_dose_response and fig_regime_km, and the studies'
# primary tables put into figures/REPORT.md in place (`make figures` writes them there too).
# The last line says how many of its arrays match sweeps/study.sha256 (the AVX-512 EPYC's).
study: $(STAMP)
	$(BIN)/python -m carryjax sweep sweeps/study.toml
	$(BIN)/python -m carryjax report study runs/study --plan sweeps/study_plan.toml \
		$(if $(wildcard figures/REPORT.md),--report figures/REPORT.md)
	@$(BIN)/python -m carryjax digests runs/study --check sweeps/study.sha256

# The studies' pilot (seeds 0-9, exploratory) and the plan written from it: rerunning it
# rewrites sweeps/study_plan.toml byte for byte (on the CPU model it was recorded on).
study-pilot: $(STAMP)
	$(BIN)/python -m carryjax sweep sweeps/study_pilot.toml
	$(BIN)/python -m carryjax plan-study runs/study_pilot --max-n 50

# The peers of the benchmark (rejax, gymnax, gymnasium, Stable-Baselines3, CPU torch) go
# into the same .venv: they pin nothing that conflicts with requirements.lock.
bench-install: $(BENCH_STAMP)

$(BENCH_STAMP): $(STAMP) requirements-bench.lock
	$(BIN)/pip install --quiet --disable-pip-version-check -r requirements.lock -r requirements-bench.lock
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python -m carryjax bench
	$(BIN)/python -m carryjax figures --bench figures/bench.json

clean:
	rm -rf $(VENV) runs .pytest_cache .cache
