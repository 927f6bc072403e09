# SPDX-License-Identifier: MIT
# The two commands of the README: `make demo` and `make test`. Each installs what is missing
# (scripts/setup.sh) and builds what is out of date first.
BUILD ?= build
JOBS ?= 2
SAMPLE_ROOT := data/samples/front3d-boxroom
SAMPLE := boxroom-1/0001
DEMO_OUT := out/demo
# A view of a room of another seed than the training set's (seed 1), rendered as the dataset is.
DEMO_ROOT := data/samples/front3d-bedroom
DEMO_SAMPLE := synth-7-00000/0001
DEMO_PHOTO := $(DEMO_ROOT)/synth-7-00000/rgb_0001.png
# reconstruct's folder for the photo: its file name without the extension
DEMO_PHOTO_DIR := $(DEMO_OUT)/reconstruct/$(basename $(notdir $(DEMO_PHOTO)))
PANOPTIC_MODEL := models/panoptic_cpu.pt
PANOPTIC_MODEL_IC := models/panoptic_cpu_ic.pt
FUZZ_BUILD ?= build-fuzz
FUZZ_SECONDS ?= 60
SHELL := /bin/bash

.PHONY: all setup configure build demo install test bench fuzz sample sample-furniture sample-bedroom dataset ablation-2d finetune-2d continue-2d continue retrain train-3d train-3d-ic paper-tables readme-picture clean

all: build

setup:
	@bash scripts/setup.sh

$(BUILD)/CMakeCache.txt:
	@bash scripts/setup.sh
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release > $(BUILD).configure.log 2>&1 || (cat $(BUILD).configure.log; exit 1)

configure: $(BUILD)/CMakeCache.txt

build: setup configure
	cmake --build $(BUILD) -j$(JOBS)

demo: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	@mkdir -p $(DEMO_OUT)
	$(BUILD)/panoptic3d inspect --data-root $(SAMPLE_ROOT) --sample $(SAMPLE) --json $(DEMO_OUT)/inspect.json --out $(DEMO_OUT)
	$(BUILD)/panoptic3d view $(DEMO_OUT) --out $(DEMO_OUT)/viewer.html
	$(BUILD)/panoptic3d predict-2d $(DEMO_PHOTO) --out $(DEMO_OUT)/predict-2d
	@echo "demo: summary in $(DEMO_OUT)/inspect.json, point clouds in $(DEMO_OUT)/*.ply"
	@echo "demo: 2D stage (models/model2d_cpu.pt) on $(DEMO_PHOTO): $(DEMO_OUT)/predict-2d/overlay.png, depth.exr, instances.json"
	@echo "demo: open $(CURDIR)/$(DEMO_OUT)/viewer.html in a browser"
	@if [ -f $(PANOPTIC_MODEL) ]; then \
	  set -e; \
	  $(BUILD)/panoptic3d reconstruct $(DEMO_PHOTO) --model $(PANOPTIC_MODEL) --out $(DEMO_OUT)/reconstruct; \
	  echo $(DEMO_SAMPLE) > $(DEMO_OUT)/reconstruct/list.txt; \
	  $(BUILD)/panoptic3d reconstruct --model $(PANOPTIC_MODEL) --pred-root $(DEMO_OUT)/reconstruct/pred \
	    --data-root $(DEMO_ROOT) --list $(CURDIR)/$(DEMO_OUT)/reconstruct/list.txt; \
	  $(BUILD)/panoptic3d evaluate --gt-root $(DEMO_ROOT) --pred-root $(DEMO_OUT)/reconstruct/pred \
	    --list $(CURDIR)/$(DEMO_OUT)/reconstruct/list.txt \
	    --voxel-size 0.06 --json $(DEMO_OUT)/reconstruct/evaluation.json; \
	  rm -rf $(DEMO_OUT)/compare; \
	  $(BUILD)/panoptic3d inspect --data-root $(DEMO_ROOT) --sample $(DEMO_SAMPLE) --json $(DEMO_OUT)/compare/inspect.json --out $(DEMO_OUT)/compare > /dev/null; \
	  for m in panoptic semantic instance; do \
	    cp $(DEMO_PHOTO_DIR)/mesh_$$m.ply $(DEMO_OUT)/compare/prediction_mesh_$$m.ply; done; \
	  $(BUILD)/panoptic3d view $(DEMO_OUT)/compare --out $(DEMO_OUT)/compare/viewer.html; \
	  echo "demo: reconstruct ($(PANOPTIC_MODEL)) of $(DEMO_PHOTO): $(DEMO_PHOTO_DIR)/ (meshes, prediction.npz, summary.json, viewer.html)"; \
	  echo "demo: ground truth and prediction side by side: open $(CURDIR)/$(DEMO_OUT)/compare/viewer.html"; \
	else \
	  echo "demo: no panoptic model file $(PANOPTIC_MODEL) yet, so no 3D reconstruction (make train-3d trains one)"; \
	fi

# The README's picture: the demo's ground truth | prediction viewer in headless chromium.
readme-picture: demo
	node scripts/screenshot.mjs $(DEMO_OUT)/compare/viewer.html docs/images/reconstruction.png 1200 520

# The paper's tables on the dataset's test list from the shipped models (make dataset first).
PAPER_TABLES_OUT ?= out/paper-tables
paper-tables: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	OMP_WAIT_POLICY=PASSIVE $(BUILD)/panoptic3d paper-tables --data-root $(DATASET_ROOT) --list test_list_3d.txt \
	  --model $(PANOPTIC_MODEL) $$([ -f $(PANOPTIC_MODEL_IC) ] && echo --model-ic $(PANOPTIC_MODEL_IC)) --oracle-instances --out $(PAPER_TABLES_OUT)

# The program, library + headers + CMake package, configs and models under PREFIX (README
# "In a program of your own").
PREFIX ?= /usr/local
install: build
	cmake --install $(BUILD) --prefix $(PREFIX)

test: build
	cd $(BUILD) && ctest --output-on-failure -j$(JOBS)

bench: build
	@for b in $(BUILD)/bench_*; do [ -x "$$b" ] && "$$b"; done

# Regenerates the shipped sample (deterministic for the seed).
sample: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	rm -rf $(SAMPLE_ROOT)
	$(BUILD)/panoptic3d make-sample --out $(SAMPLE_ROOT) --seed 1 --views 1

# Regenerates the shipped furniture sample (panoptic3d synth; deterministic for the seed). The
# shipped data/samples/front3d-furniture was made by the generator of commit 5e00e75 (split by
# model, one point light; the tests of the readers, the 3D network and the trainers use it); this
# target now makes the path-traced kind (other furniture, other pixels) and would change the
# numbers those tests assert.
sample-furniture: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	rm -rf data/samples/front3d-furniture
	$(BUILD)/panoptic3d synth --out data/samples/front3d-furniture --rooms 1 --seed 4 --views-per-room 2 --threads 2

# Regenerates the shipped bedroom sample (byte for byte): two views of room 0 of seed 7, rendered by
# today's generator as make dataset is; the demo photo and the shipped 3D model's test.
sample-bedroom: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	rm -rf data/samples/front3d-bedroom
	$(BUILD)/panoptic3d synth --out data/samples/front3d-bedroom --rooms 1 --seed 7 --views-per-room 2 --threads 2

# The synthetic training/evaluation dataset (resumable; rerun after an interruption): 1000 rooms
# of the paper's split, path-traced. The shipped models were trained on the first 60 rooms of
# seed 1 of the generator of commit 5e00e75 (runs/synth), which this generator no longer makes.
DATASET_ROOT ?= runs/dataset
DATASET_ROOMS ?= 1000
dataset: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	GLIBC_TUNABLES=glibc.malloc.hugetlb=1 $(BUILD)/panoptic3d synth --out $(DATASET_ROOT) --rooms $(DATASET_ROOMS) --seed 1 --threads $(JOBS)

# The 2D stage's augmentation / weight-decay / precision ablation on the dataset (resumable: rerun
# continues; scripts/ablation_2d.sh): the cpu config and configs/cpu_blur_noise.json,
# cpu_weight_decay.json, cpu_blur_noise_weight_decay.json, cpu_bf16.json, ABLATION_ITERATIONS each,
# scored on the validation list.
ABLATION_OUT ?= runs/ablation2d
ABLATION_ITERATIONS ?= 3000
ablation-2d: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	scripts/ablation_2d.sh $(BUILD)/panoptic3d $(DATASET_ROOT) $(ABLATION_OUT) $(ABLATION_ITERATIONS)

# The 2D fine-tuning ablation (scripts/ablation_2d.sh with ABLATION_CONFIGS and ABLATION_INIT;
# resumable): the shipped 2D model fine-tuned by configs/cpu_finetune.json (160x120, the control),
# cpu_input320_finetune.json (320x240 input) and cpu_mask28_finetune.json (28x28 masks),
# FINETUNE_ITERATIONS each, scored with the shipped model itself on the validation list.
FINETUNE_OUT ?= runs/finetune2d
FINETUNE_ITERATIONS ?= 4000
finetune-2d: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	ABLATION_CONFIGS="cpu_finetune cpu_input320_finetune cpu_mask28_finetune" ABLATION_INIT=models/model2d_cpu.pt \
	  scripts/ablation_2d.sh $(BUILD)/panoptic3d $(DATASET_ROOT) $(FINETUNE_OUT) $(FINETUNE_ITERATIONS)

# The shipped 2D model trained on at the cpu learning rate (configs/cpu_continue2d.json; the
# same script, resumable), scored beside the shipped model on the validation list.
CONTINUE2D_OUT ?= runs/continue2d
CONTINUE2D_ITERATIONS ?= 8000
continue-2d: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	ABLATION_CONFIGS="cpu_continue2d" ABLATION_INIT=models/model2d_cpu.pt \
	  scripts/ablation_2d.sh $(BUILD)/panoptic3d $(DATASET_ROOT) $(CONTINUE2D_OUT) $(CONTINUE2D_ITERATIONS)

# The shipped models trained on, as one resumable chain (scripts/continue_cpu.sh; rerun continues):
# the dataset, the shipped 2D model continued by cpu_continue2d, cpu_continue2d_fine_masks,
# cpu_continue2d_rel_depth and cpu_continue2d_fine_masks_rel_depth (CONTINUE2D_ITERATIONS; the
# winner by val abs-rel and mask AP50 ranks goes on), their evaluate-2d JSONs beside the shipped model's, the shipped 3D stage carried over
# to the winner
# (cpu_adapt3d), and the paper's tables of both pairs on CONTINUE_TABLE_VIEWS test views. Run
# folders under $(CONTINUE_OUT): continue2d, adapt3d, paper_tables_new, paper_tables_start.
CONTINUE_OUT ?= runs/continue
CONTINUE_TABLE_VIEWS ?= 250
continue: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	scripts/continue_cpu.sh $(BUILD)/panoptic3d $(DATASET_ROOT) $(CONTINUE_OUT) $(CONTINUE2D_ITERATIONS) $(CONTINUE_TABLE_VIEWS)

# The whole retraining in one resumable chain (scripts/retrain_cpu.sh; rerun continues): the
# dataset, the 2D ablation, the winner's 2D model to the config's iterations and its
# evaluate-2d JSONs, the cpu 3D stage on it, the IC baseline, the paper's tables. Run folders
# under $(RETRAIN_OUT): ablation2d, train2d, train3d, train3d_ic, paper_tables.
RETRAIN_OUT ?= runs
retrain: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	scripts/retrain_cpu.sh $(BUILD)/panoptic3d $(DATASET_ROOT) $(RETRAIN_OUT) $(ABLATION_ITERATIONS)

# The cpu 3D stage on the dataset, from the shipped 2D model (resumable: rerun continues from the
# run folder's checkpoint). RANKS=N: N data-parallel processes on this machine
# (scripts/train_ranks.sh; the config's batch_size must be at least N).
TRAIN3D_OUT ?= runs/train3d_cpu
# The shipped 3D model: make dataset DATASET_ROOMS=300 && make train-3d (the one before it:
# DATASET_ROOMS=100, TRAIN3D_CONFIG=cpu_5k). TRAIN3D_INIT=MODEL (optionally with
# TRAIN3D_MODEL2D=FILE) starts a new run from a panoptic model file (`train --init`), e.g. the
# shipped 3D stage carried over to a fine-tuned 2D stage:
#   make train-3d TRAIN3D_CONFIG=cpu_adapt3d TRAIN3D_INIT=models/panoptic_cpu.pt TRAIN3D_MODEL2D=NEW_2D.pt
TRAIN3D_CONFIG ?= cpu
TRAIN3D_INIT ?=
TRAIN3D_MODEL2D ?=
RANKS ?= 1
TRAIN_LAUNCH = $(if $(filter-out 1,$(RANKS)),RANKS=$(RANKS) scripts/train_ranks.sh,)
train-3d: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	OMP_WAIT_POLICY=PASSIVE $(TRAIN_LAUNCH) $(BUILD)/panoptic3d train --stage 3d --config $(TRAIN3D_CONFIG) --data-root $(DATASET_ROOT) --out $(TRAIN3D_OUT) \
	  $$([ -f $(TRAIN3D_OUT)/checkpoint.pt ] && echo --resume || echo $(if $(TRAIN3D_INIT),--init $(TRAIN3D_INIT)) $(if $(TRAIN3D_MODEL2D),--model2d $(TRAIN3D_MODEL2D)))

# The same for the "w/o instance propagation + IC" baseline (configs/cpu_ic.json).
TRAIN3D_IC_OUT ?= runs/train3d_cpu_ic
# Paired with the shipped 3D model: TRAIN3D_IC_CONFIG=cpu_5k_ic
TRAIN3D_IC_CONFIG ?= cpu_ic
train-3d-ic: setup configure
	cmake --build $(BUILD) -j$(JOBS) --target panoptic3d
	OMP_WAIT_POLICY=PASSIVE $(TRAIN_LAUNCH) $(BUILD)/panoptic3d train --stage 3d --config $(TRAIN3D_IC_CONFIG) --data-root $(DATASET_ROOT) --out $(TRAIN3D_IC_OUT) \
	  $$([ -f $(TRAIN3D_IC_OUT)/checkpoint.pt ] && echo --resume)

# libFuzzer targets of every file reader: FUZZ_SECONDS each, seeds from tests/fuzz/<target>/,
# new interesting inputs collected in $(FUZZ_BUILD)/corpus/<target>/.
fuzz: setup
	cmake -S . -B $(FUZZ_BUILD) -DP3D_FUZZ=ON -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo > $(FUZZ_BUILD).configure.log 2>&1 || (cat $(FUZZ_BUILD).configure.log; exit 1)
	cmake --build $(FUZZ_BUILD) -j$(JOBS)
	@for f in $(FUZZ_BUILD)/fuzz_*; do \
	  [[ -x $$f && $$f != *.* ]] || continue; name=$$(basename $$f); seeds=tests/fuzz/$${name#fuzz_}; corpus=$(FUZZ_BUILD)/corpus/$${name#fuzz_}; \
	  mkdir -p $$corpus; echo "== $$name ($(FUZZ_SECONDS) s, seeds $$seeds)"; \
	  if ! $$f -max_total_time=$(FUZZ_SECONDS) -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
	      -artifact_prefix=$(FUZZ_BUILD)/ $$corpus $$seeds > $(FUZZ_BUILD)/$$name.log 2>&1; then \
	    tail -40 $(FUZZ_BUILD)/$$name.log; echo "fuzz: $$name FAILED (log: $(FUZZ_BUILD)/$$name.log)"; exit 1; fi; \
	  grep -E "^stat::(number_of_executed_units|new_units_added)" $(FUZZ_BUILD)/$$name.log; \
	done; echo "fuzz: all targets ran $(FUZZ_SECONDS) s without a crash"

clean:
	rm -rf $(BUILD) $(FUZZ_BUILD) out
