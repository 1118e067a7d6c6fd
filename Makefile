# The two commands: `make demo` serves the inspector on the sample logs (http://127.0.0.1:8080),
# `make test` runs lint, format check and the test suite. Both bootstrap what they need.
PORT ?= 8080
# Empty: the inspector's default, the synthetic sample logs, then the real nuScenes keyframe
# (model/detector/zoo.py: SAMPLE_LOGS).
LOGS ?=
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test bootstrap bench sample-logs retrain retrain-smoke check check-nuscenes bench-nuscenes

bootstrap:
	@bash scripts/bootstrap.sh

demo: bootstrap
	$(BIN)/priorlens inspect $(LOGS) --host 127.0.0.1 --port $(PORT)

test: bootstrap
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q

bench: bootstrap
	$(BIN)/python bench/run --json bench/last-run.json

# Regenerates the committed sample logs: two logs of the test preset, and the real nuScenes
# keyframe of ../shared/data/nuscenes-demo (mmdetection3d's demo files) imported from its info file.
DEMO_INFO := ../shared/data/nuscenes-demo/n015-2018-07-24-11-22-45+0800.pkl
sample-logs: bootstrap
	$(BIN)/priorlens synth --preset test --logs 2 --frames 30 --seed 0 --out sample_logs --sample --workers 2
	rm -rf build/nuscenes-demo
	$(BIN)/priorlens import mmdet3d $(DEMO_INFO) --data-root $(dir $(DEMO_INFO)) --out build/nuscenes-demo
	rm -rf sample_logs/nuscenes-demo
	mv build/nuscenes-demo/n015-2018-07-24-11-22-45_0800 sample_logs/nuscenes-demo
	$(BIN)/python scripts/sample_logs_readme.py sample_logs

# Retrains everything we ship from scratch (data, backbone, the decoders), ships the checkpoints
# and rewrites docs/results.md: about 7 h on 2 cores, resumable. See scripts/retrain.sh.
retrain:
	bash scripts/retrain.sh

# The same chain at a toy size in a copy of the repository (build/retrain-smoke, from the last
# commit): checks that every stage runs and ships, in about ten minutes; nothing here is touched.
retrain-smoke:
	rm -rf build/retrain-smoke
	git clone -q . build/retrain-smoke
	RETRAIN_SCALE=smoke bash build/retrain-smoke/scripts/retrain.sh
	@ls build/retrain-smoke/sample_logs/checkpoints/detector-*.safetensors build/retrain-smoke/docs/results.md

# The nuScenes devkit opens an export of the sample logs, its boxes per camera match ours and its
# detection evaluation of the ground truth gives AP 1 (scripts/nuscenes_devkit_check.py; docs/nuscenes.md).
check-nuscenes: bootstrap
	@bash scripts/nuscenes_env.sh
	@rm -rf build/nuscenes-check
	$(BIN)/priorlens export sample_logs/test-000000 sample_logs/test-000001 --format nuscenes --out build/nuscenes-check
	$(BIN)/priorlens eval --checkpoint sample_logs/checkpoints/detector-feat-loc-query \
		--logs sample_logs/test-000000 sample_logs/test-000001 --cache build/nuscenes-check-cache \
		--json build/nuscenes-check-ours.json --results-out build/nuscenes-check-results.json --force
	.venv-nuscenes/bin/python scripts/nuscenes_devkit_check.py build/nuscenes-check \
		sample_logs/test-000000 sample_logs/test-000001 \
		--results build/nuscenes-check-results.json --ours build/nuscenes-check-ours.json

# The devkit's render_sample against our six cameras and BEV on one exported frame (>= 20x).
bench-nuscenes: bootstrap
	@bash scripts/nuscenes_env.sh
	$(BIN)/python bench/nuscenes_render.py --rounds 5

# Checks beyond the test suite, too slow or too networked for CI (a second environment).
check: check-nuscenes bench-nuscenes
