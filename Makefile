# dqn_patrol: `make train` trains one agent, `make test` runs the tests; both set up .venv first.
PY      := .venv/bin/python
STAMP   := .venv/.installed
ARGS    ?=
comma   := ,

SEEDS    ?= 20
LAUNCHER ?= joblib
BATCHED  ?= 1

.PHONY: install train test test-all test-tune test-slurm test-ray slurm-up slurm-down ray-up ray-down lint tensorboard table2 extensions study mechanism classic pretrained tune faults bench peer time-setup clean

install: $(STAMP)

# The installer is uv where it runs (on PATH, else bootstrapped by pip into .uv/, a few seconds; -qq: pip's notes
# on this machine's own pip configuration are no concern of ours), pip otherwise.
# One resolve installs torch's CPU wheel and what `make train` and `make test` need (the test extra); the other
# extras (lint, tune, bench, classic, slurm, ray) are installed by their own targets below. torch is pinned by its local
# version, 2.13.0+cpu, so no resolve can swap in the CUDA build of several GB that PyPI's torch 2.13.0 is; pip
# finds the CPU wheel where its configuration says (here find-links /opt/wheels), and uv, which reads no pip
# configuration, is given the same find-links. Elsewhere, point both at PyTorch's CPU index:
# PIP_EXTRA_INDEX_URL=URL UV_EXTRA_INDEX_URL=URL make install. Idempotent: reruns only when pyproject.toml changes.
UV    := $(or $(shell command -v uv 2>/dev/null),.uv/bin/uv)
# Where no +cpu wheel exists (macOS): make install TORCH=torch==2.13.0
TORCH ?= torch==2.13.0+cpu
FIND_LINKS = $(sort $(shell python3 -m pip config get global.find-links 2>/dev/null) $(PIP_FIND_LINKS))
# $(call pip_install,REQUIREMENTS): into .venv, with uv where .uv or PATH has it, else with pip. uv compiles the
# bytecode as pip does: without it every process compiles torch's modules again where PYTHONDONTWRITEBYTECODE is set
# (importing torch took 7.1 s instead of 3.0-3.5 s here, a cost every CLI run and test paid).
pip_install = if test -x $(UV); then UV_PYTHON_DOWNLOADS=never $(UV) pip install -q --compile-bytecode --python $(PY) \
	$(addprefix --find-links ,$(FIND_LINKS)) '$(TORCH)' $(1); else $(PY) -m pip install -q '$(TORCH)' $(1); fi

$(STAMP): pyproject.toml
	test -x $(UV) || PIP_ROOT_USER_ACTION=ignore python3 -m pip install -qq --target .uv uv || \
		{ rm -rf .uv; echo "make install: pip could not fetch uv, so pip installs"; }
	test -x $(PY) || if test -x $(UV); then $(UV) venv -q --python "$$(command -v python3)" .venv; \
		else python3 -m venv .venv; fi
	$(call pip_install,-e '.[test]')
	touch $(STAMP)

# An extra for the target that needs it: make lint installs the lint extra once (again when pyproject.toml
# changes), and so on for each extra; make install-EXTRA (install-tune, install-bench, ...) installs one by hand.
.venv/.installed-%: $(STAMP)
	$(call pip_install,-e '.[test$(comma)$*]')
	touch $@

install-%: .venv/.installed-% ;

train: install
	$(PY) -m dqn_patrol.train $(ARGS)

# make test: every test but the long end-to-end ones (marked slow), on every core (pytest-xdist: these tests share
# no port or dir); make test-all: all of them, one at a time (the long ones start servers and sweeps on every
# core themselves). CI runs both. Tests of an optional engine (markers tune, slurm, ray) run under their own
# targets, which install it.
ENGINES := not tune and not slurm and not ray
test: install
	$(PY) -m pytest -m "not slow and $(ENGINES)" -n auto --dist worksteal

test-all: install
	$(PY) -m pytest -m "$(ENGINES)"

test-tune: .venv/.installed-tune
	$(PY) -m pytest -m tune

lint: .venv/.installed-lint
	$(PY) -m ruff check dqn_patrol tests experiments cluster
	$(PY) -m ruff format --check dqn_patrol tests experiments cluster
	$(PY) -m mypy

# Table 2 of the paper: 4 variants x SEEDS seeds + the env.segments=1 ablation, aggregated into experiments/table2/.
table2: install
	SEEDS=$(SEEDS) LAUNCHER=$(LAUNCHER) BATCHED=$(BATCHED) PYTHON=$(PY) bash experiments/table2.sh

# The DQN extensions (conf/algo/ presets) on ring30 with mu = 0, EXT_SEEDS seeds each in one batched job, then
# the table: experiments/extensions/ (extensions.md, extensions.csv, completion.png).
# Every file of conf/algo/ is a preset. Only the full 20-seed run replaces the committed table; a smaller one
# (EXT_SEEDS=2) writes its report beside its sweep (EXT_OUT to choose).
EXT_SEEDS ?= 20
EXT_SWEEP ?= multirun/extensions/seeds$(EXT_SEEDS)
EXT_OUT ?= $(if $(filter 20,$(EXT_SEEDS)),experiments/extensions,$(EXT_SWEEP)/report)
EXT_ALGOS := $(subst $(eval) ,$(comma),$(strip $(basename $(notdir $(wildcard conf/algo/*.yaml)))))
# Then Rainbow's ablation: algo=rainbow without each of its six parts (conf/ablation/), into the same sweep.
EXT_ABLATIONS := $(subst $(eval) ,$(comma),$(strip $(basename $(notdir $(wildcard conf/ablation/*.yaml)))))
EXT_RUN = $(PY) -m dqn_patrol.train -m variant=dqn seed=0 train.num_seeds=$(EXT_SEEDS) train.max_env_steps=60000 \
	train.progress=false hydra/launcher=joblib 'hydra.sweep.dir=$(EXT_SWEEP)' 'hydra.sweep.subdir=$${algo}'
extensions: install
	$(EXT_RUN) algo=$(EXT_ALGOS); s1=$$?; $(EXT_RUN) algo=rainbow ablation=$(EXT_ABLATIONS); s2=$$?; \
	$(PY) -m dqn_patrol.analysis.extensions $(EXT_SWEEP) --out $(EXT_OUT) && exit $$((s1 || s2))

# The study (experiments/study.py): parts A-E, 20 seeds a cell, two cells at a time; restartable (finished cells
# are reported, not retrained). Only the full study writes experiments/study/; STUDY_ARGS="--seeds 2" is a quick one.
STUDY_ARGS ?=
study: install
	$(PY) -m experiments.study $(STUDY_ARGS)

# The mechanism study (experiments/mechanism.py), pre-registered in experiments/mechanism/design.md: dqn, double,
# nstep x mu / (1 - gamma) x gamma, 40 seeds a cell, budgets from a pilot; restartable. Only the full study writes
# experiments/mechanism/; MECHANISM_ARGS="--seeds 2 --pilot-seeds 2 --budgets 1000,2000 --eval-period 1000" is a
# quick one (its report goes beside its sweep).
MECHANISM_ARGS ?=
mechanism: install
	$(PY) -m experiments.mechanism $(MECHANISM_ARGS)

# The committed pretrained agent: the paper's changeable-mu DQN on ring30, seed 0, trained to its first greedy
# loop; only what evaluate reads is kept (python -m dqn_patrol.evaluate pretrained/changeable_ring30 --gif).
PRETRAINED := pretrained/changeable_ring30
pretrained: install
	rm -rf $(PRETRAINED)
	$(PY) -m dqn_patrol.train train.progress=false hydra.run.dir=$(PRETRAINED)
	rm -rf $(PRETRAINED)/.hydra $(PRETRAINED)/.lock $(PRETRAINED)/events.out.tfevents.* $(PRETRAINED)/train.log

# The DQN on classic control against RL Zoo's and CleanRL's figures (experiments/classic.py): every conf/zoo/
# preset x dqn, rainbow_lite, rainbow, 20 seeds a cell, two cells at a time; restartable. The `classic` extra
# (Box2D for LunarLander, pygame for --gif) is installed here. CLASSIC_ARGS="--seeds 2 --presets cartpole
# --algos dqn" is a smoke run (its report goes beside its runs).
CLASSIC_ARGS ?=
classic: .venv/.installed-classic
	$(PY) -m experiments.classic $(CLASSIC_ARGS)

# Hyperparameter tuning with Optuna (the `tune` extra, installed here): TPE over conf/hydra/sweeper/tune.yaml's
# search space, TUNE_TRIALS trials of TUNE_SEEDS batched seeds, then the best and the defaults on held-out seeds
# (experiments/tune.sh). Report: experiments/tune/ (tune.md, trials.csv, objective.png) for the committed
# settings, else the sweep's report/. Rerunning reports finished trials instead of retraining them.
TUNE_TRIALS ?= 30
TUNE_SEEDS ?= 8
TUNE_SWEEP ?= multirun/tune/trials$(TUNE_TRIALS)_seeds$(TUNE_SEEDS)
TUNE_OUT ?= $(if $(and $(filter 30,$(TUNE_TRIALS)),$(filter 8,$(TUNE_SEEDS))),experiments/tune,$(TUNE_SWEEP)/report)
tune: .venv/.installed-tune
	TRIALS=$(TUNE_TRIALS) SEEDS=$(TUNE_SEEDS) SWEEP=$(TUNE_SWEEP) OUT=$(TUNE_OUT) PYTHON=$(PY) bash experiments/tune.sh

# A real single-node Slurm cluster on this machine (root and apt: cluster/slurm/up.sh installs slurm-wlm, munge,
# slurmdbd and MariaDB where missing; state in /tmp/dqn_patrol_slurm). Then: make table2 LAUNCHER=slurm SEEDS=2.
# make slurm-down stops exactly what it started.
slurm-up:
	bash cluster/slurm/up.sh

slurm-down:
	bash cluster/slurm/down.sh

# tests/test_slurm.py (marker slurm, about 3.5 min). Brings the cluster up first (root needed) and leaves it up.
test-slurm: .venv/.installed-slurm
	bash cluster/slurm/up.sh
	$(PY) -m pytest -m slurm

# A single-node Ray cluster on 127.0.0.1 (cluster/ray/up.sh, state in /tmp/dqn_patrol_ray) for
# hydra/launcher=ray_cluster, the `ray` extra installed first; a shell that sweeps on it by hand needs
# `source cluster/ray/env.sh` (make table2 LAUNCHER=ray_cluster does it). make ray-down stops it, and no other Ray.
ray-up: .venv/.installed-ray
	PYTHON=$(PY) bash cluster/ray/up.sh

ray-down:
	PYTHON=$(PY) bash cluster/ray/down.sh

test-ray: .venv/.installed-ray
	$(PY) -m pytest -m ray

# 200 runs (50 jobs of 4 seeds) with a fault every other job, each of 8 kinds 3 times or more (a SIGKILL mid-run
# or inside the final writes, a corrupted checkpoint, one swapped for a FIFO or a link, a full disk, a second writer
# after the locks are deleted, a nested writer), rerun until complete: experiments/faults.txt. The full-disk fault needs root (a tmpfs mount); without it those jobs are killed instead.
faults: install
	$(PY) -m experiments.faults | tee experiments/faults.txt

# Speed against Stable-Baselines3 (a bench-only dependency), a K sweep, a profile, each preset's learning step:
# experiments/bench/results.md (docs/speed.md). ARGS=--quick: a smoke run.
bench: .venv/.installed-bench
	$(PY) -m experiments.bench.run $(ARGS)

# Learning outcomes against Stable-Baselines3's DQN (the bench extra) on ring30 at mu = 0, 20 seeds a side, as
# pre-registered in experiments/peer/design.md: experiments/peer/ (runs.csv, report.md; docs/peer.md). Restartable;
# PEER_ARGS="--seeds 2 --budget 3000" is a smoke run (its report beside its runs).
PEER_ARGS ?=
peer: .venv/.installed-bench
	$(PY) -m experiments.peer $(PEER_ARGS)

# The README's set-up times: make install (empty caches, then filled) and make test on fresh clones of HEAD,
# medians of 3 rounds, with the CPU and the date, into experiments/setup/times.json (about 10 minutes here).
time-setup: install
	$(PY) -m experiments.setup_times

# TensorBoard on HOST:PORT (this machine only by default: HOST=0.0.0.0 serves every interface).
PORT ?= 6006
HOST ?= 127.0.0.1
tensorboard: install
	.venv/bin/tensorboard --logdir $(or $(LOGDIR),outputs) --port $(PORT) --host $(HOST)

clean:
	rm -rf outputs multirun .pytest_cache .mypy_cache .ruff_cache
