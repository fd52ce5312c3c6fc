# mfpm_ros developer entry points. `make demo` runs the main job, `make test` the test suite;
# both create the environment first when it is missing or out of date.
VENV ?= .venv
PY := $(VENV)/bin/python
# A sourced apt install of ROS 2 Jazzy (ROS_DISTRO=jazzy) is used instead of the PyPI wheels.
ifeq ($(ROS_DISTRO),jazzy)
ROS_SOURCE ?= system
else
ROS_SOURCE ?= pip
endif
STAMP := $(VENV)/.mfpm-installed
# Two workers, one test file each at a time (a file's nodes are started once per module): the
# suite waits on node processes and DDS as much as it computes. Measured on 2 cores: 514 tests
# in 11.5 min with -n 2 on a quiet machine (2026-12-16, Intel Xeon; 502 in 13.9 min with a
# benchmark beside it), 520 in 9.3-9.9 min (2026-12-17, AMD EPYC; 10.7-14.2 min in a clean
# clone, the slower on a noisy day), on a noisy 2026-12-22 (AMD EPYC) 520 in 11.6 min in the
# checkout, 522 in 13.6 min in a clean clone with ../shared and 12.7 min (509 run, 13 skipped)
# in one without; that afternoon 523 in 11.9 min in a clean clone with ../shared (16.8 min
# with the environment built first, as CI does) and 11.6 min (510 run, 13 skipped) in one
# without; that evening 525 in 8.9 min in the checkout, 11.7 min in a clean clone with ../shared
# (16.4 min with the environment) and 11.8 min (512 run, 13 skipped) in one without; against
# 20.5 min for 466 tests in one process. PYTEST_ARGS= runs it in one
# process.
# -rs lists every test not run with its reason (in a clone without ../shared: the data it needs).
PYTEST_ARGS ?= -n 2 --dist loadfile -rfEs

.PHONY: venv test demo bench bench-quick bench-bodies open-model pose-prior lifter node-bench soak clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml scripts/make_venv.sh scripts/find_python312.sh
	scripts/make_venv.sh $(VENV) $(ROS_SOURCE)
	touch $@

test: venv
	$(PY) -m pytest $(PYTEST_ARGS)

demo: venv
	$(PY) -m mfpm_ros.tools.demo

# Anny's first model construction takes about a minute; it is cached where the tests cache it.
open-model: venv
	ANNY_CACHE_DIR=$${ANNY_CACHE_DIR:-$(CURDIR)/.cache/anny} $(PY) -m mfpm_ros.model.open_model_build -o mfpm_ros/data/open_body_neutral.npz

# The learned initial pose (mfpm_ros/lifter), trained on the CPU from the retargeted CMU corpus's
# train subjects (out/mocap/cmu_retargeted.npz, see pose-prior): fixed seeds, one thread, the
# batches made in the trainer's own process (--workers 0; the batches are the same with data
# processes, each batch is seeded by its number). The shipped weights are these 10000 steps,
# the schedule's full length (40 min on one quiet core, 2026-12-16). Prints the loss curve,
# draws docs/lifter/training.png, writes mfpm_ros/data/open_lifter.npz.
LIFTER_STEPS ?= 10000
lifter: venv out/mocap/cmu_retargeted.npz
	OMP_NUM_THREADS=1 $(PY) -m mfpm_ros.lifter.training.train --data mocap --corpus out/mocap/cmu_retargeted.npz --steps $(LIFTER_STEPS) --eval-every 250 --workers 0 --out mfpm_ros/data/open_lifter.npz --png docs/lifter/training.png

# real-motion needs the retargeted CMU corpus that `make pose-prior` writes
bench: venv bench-bodies out/mocap/cmu_retargeted.npz
	$(PY) -m mfpm_ros.bench.cli --setting all --json docs/bench/results.json --plots docs/bench --markdown docs/bench/results.md

bench-quick: venv bench-bodies out/mocap/cmu_retargeted.npz
	$(PY) -m mfpm_ros.bench.cli --quick --setting all --json out/bench-quick.json --plots out/bench-quick

# The open pose prior, rebuilt from the CMU BVH files: every clip retargeted onto the open body
# model (out/mocap/cmu_retargeted.npz, about 15 CPU-minutes), then the mixture fitted to the
# train subjects' poses (mfpm_ros/data/open_pose_prior.npz). Deterministic for the same files.
CMU_BVH_DIR ?= $(CURDIR)/../shared/mocap/cmu
POSE_PRIOR_JOBS ?= 2
pose-prior: venv
	OMP_NUM_THREADS=1 $(PY) -m mfpm_ros.mocap retarget --bvh-dir $(CMU_BVH_DIR) --jobs $(POSE_PRIOR_JOBS) -o out/mocap/cmu_retargeted.npz
	OMP_NUM_THREADS=1 $(PY) -m mfpm_ros.mocap prior --corpus out/mocap/cmu_retargeted.npz -o mfpm_ros/data/open_pose_prior.npz

out/mocap/cmu_retargeted.npz:
	OMP_NUM_THREADS=1 $(PY) -m mfpm_ros.mocap retarget --bvh-dir $(CMU_BVH_DIR) --jobs $(POSE_PRIOR_JOBS) -o $@

# The proportions setting's ground-truth bodies, made by Anny (its model with a few local changes
# is built once, about a minute, then cached like open-model's); remade when the model changes.
BENCH_BODIES := .cache/bench_bodies/proportions.npz
bench-bodies: $(BENCH_BODIES)

$(BENCH_BODIES): mfpm_ros/data/open_body_neutral.npz mfpm_ros/bench/synth/anny_bodies.py | venv
	ANNY_CACHE_DIR=$${ANNY_CACHE_DIR:-$(CURDIR)/.cache/anny} $(PY) -m mfpm_ros.bench.synth.anny_bodies -o $@

node-bench: venv
	$(PY) -m mfpm_ros.bench.node_bench --people 1 --json out/node-bench-1.json
	$(PY) -m mfpm_ros.bench.node_bench --people 2 --json out/node-bench-2.json

soak: venv
	$(PY) -m mfpm_ros.bags.soak --minutes $(or $(MINUTES),30)

clean:
	rm -rf out build install log .pytest_cache
