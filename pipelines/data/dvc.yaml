# The data stages (demos, stores, controllers, the expert's runs, the method code): a part of the pipeline of ../../dvc.yaml in a file of its own, so that DVC, which
# rewrites the whole lock file of a stage's dvc.yaml after every stage, rewrites this small
# dvc.lock instead of the root's (docs/budgets.md). Its stages are named with the file:
# `dvc repro pipelines/data/dvc.yaml:generate_demos@door`; a plain `dvc repro` at the root runs them,
# as the root's stages depend on their outputs.
vars:
  - ../../params.yaml   # the root's params.yaml; every stage has wdir: ../.. (paths, params and commands from the root)
stages:
  generate_demos:
    foreach: ${base.tasks}
    do:
      wdir: ../..
      cmd: korol-stage generate-demos --task ${item} --out data/demos/${item}
      deps:
        - stages/generate_demos.py
        - korol/tasks
        - korol/experts
        - korol/data/episodes.py
        - korol/workers.py
      params:
        - generate_demos
      outs:
        # persist: a rerun after a kill keeps the finished episodes and rolls out the rest
        - data/demos/${item}:
            persist: true

  build_dataset:
    foreach: ${base.tasks}
    do:
      wdir: ../..
      cmd: >-
        korol-stage build-dataset --task ${item}
        --demos data/demos/${item} --out data/datasets/${item}.zarr
      deps:
        - stages/build_dataset.py
        - korol/data/store.py
        - korol/data/dct.py
        - korol/data/split.py
        - korol/data/episodes.py
        - data/demos/${item}
      params:
        - base.seed
        - build_dataset
      outs:
        - data/datasets/${item}.zarr

  train_controller:
    foreach: ${base.tasks}
    do:
      wdir: ../..
      cmd: >-
        korol-stage train-controller --task ${item}
        --dataset data/datasets/${item}.zarr --out models/${item}/controller.pt
        --metrics metrics/${item}/controller.json
      deps:
        - stages/train_controller.py
        - korol/training/controller.py
        - korol/models/controller.py
        - korol/checkpoint.py
        - korol/rollout
        - korol/tasks
        - data/datasets/${item}.zarr
      params:
        - base.seed
        - train_controller
      outs:
        - models/${item}/controller.pt
      metrics:
        - metrics/${item}/controller.json:
            cache: false
      plots:
        - metrics/${item}/controller_loss.csv:
            cache: false
            x: epoch
            y: val_loss

  expert_runs:
    # the task expert's own rollout of every evaluation case, once per task: each open-loop
    # evaluate stage reads it for the plan error instead of rolling the expert out again
    foreach: ${base.tasks}
    do:
      wdir: ../..
      cmd: korol-stage expert-runs --task ${item} --out data/expert_runs/${item}.npz
      deps:
        - stages/expert_runs.py
        - korol/evaluation/expert_runs.py
        - korol/workers.py
        - korol/tasks
        - korol/experts
      params:
        - evaluate
        - generate_demos.expert_dir
      outs:
        - data/expert_runs/${item}.npz

  method_code:
    wdir: ../..
    # what each variant's results depend on (korol/methods/_code.py), one pair of files per
    # variant of params.yaml methods: its settings and the hashes of the modules its method
    # imports, and how its checkpoint is run (controller_state, closed_loop_replan_every, agent:
    # only the evaluate stages depend on that one, and it holds the hashes of the evaluation
    # harness: korol/methods/_code.py EVALUATION_CODE). Runs on every repro (always_changed: a
    # variant's own `module:` may live anywhere, outside any path this stage could list; one
    # process, 5-13 s here) but rewrites the same content unless a variant's code or settings
    # changed, so only that variant's stages rerun.
    cmd: korol-stage method-code --all --out-dir build/methods
    always_changed: true
    deps:
      - stages/method_code.py
      - stages/evaluate.py
      - korol
    params:
      - methods
    outs:
      - build/methods:
          cache: false
