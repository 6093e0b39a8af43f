# The pipeline of ../shared/DESIGN.md "Data flow", one stage per `korol-stage` command.
# Tasks and method variants come from params.yaml (base.tasks, base.methods, methods).
stages:
  generate_demos:
    foreach: ${base.tasks}
    do:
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
      cmd: >-
        korol-stage train-controller --task ${item}
        --dataset data/datasets/${item}.zarr --out models/${item}/controller.pt
        --metrics metrics/${item}/controller.json
      deps:
        - stages/train_controller.py
        - korol/training/controller.py
        - korol/models/controller.py
        - korol/checkpoint.py
        - korol/evaluation/execute.py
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

  method_code:
    # what each variant's results depend on (korol/methods/_code.py), one pair of files per
    # variant of params.yaml methods: its settings and the hashes of the modules its method
    # imports, and how its checkpoint is run (controller_state, closed_loop_replan_every, agent:
    # only the evaluate stages depend on that one, and it holds the hashes of the evaluation
    # harness: korol/methods/_code.py EVALUATION_CODE). Reruns on any change to korol or methods (one
    # process, a few seconds) but rewrites the same content unless a variant's code or settings
    # changed, so only that variant's stages rerun.
    cmd: korol-stage method-code --all --out-dir build/methods
    deps:
      - stages/method_code.py
      - stages/evaluate.py
      - korol
    params:
      - methods
    outs:
      - build/methods:
          cache: false

  train:
    matrix:
      task: ${base.tasks}
      method: ${base.methods}
    cmd: >-
      korol-stage train --task ${item.task} --method ${item.method}
      --dataset data/datasets/${item.task}.zarr --out models/${item.task}/${item.method}.pt
      --metrics metrics/${item.task}/${item.method}_train.json --plots plots/train/${item.task}
    deps:
      - stages/train.py
      - build/methods/${item.method}.json
      - data/datasets/${item.task}.zarr
    params:
      - base.seed
      - base.device
    metrics:
      - metrics/${item.task}/${item.method}_train.json:
          cache: false
    outs:
      - models/${item.task}/${item.method}.pt
      # per-epoch curves (KOROL: losses, refits, K's spectral radius); report draws them
      - plots/train/${item.task}/${item.method}.csv:
          cache: false

  expert_runs:
    # the task expert's own rollout of every evaluation case, once per task: each open-loop
    # evaluate stage reads it for the plan error instead of rolling the expert out again
    foreach: ${base.tasks}
    do:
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

  evaluate:
    matrix:
      task: ${base.tasks}
      method: ${base.methods}
    cmd: >-
      korol-stage evaluate --task ${item.task} --method ${item.method}
      --model models/${item.task}/${item.method}.pt --controller models/${item.task}/controller.pt
      --expert-runs data/expert_runs/${item.task}.npz
      --out metrics/${item.task}/${item.method}.json --videos plots/rollouts/${item.task}/${item.method}
    deps:
      - build/methods/${item.method}.json
      - build/methods/${item.method}.evaluate.json
      - models/${item.task}/${item.method}.pt
      - models/${item.task}/controller.pt
      - data/expert_runs/${item.task}.npz
    params: &evaluate_params
      - evaluate
      - generate_demos.image_size
      - generate_demos.expert_dir
    metrics:
      - metrics/${item.task}/${item.method}.json:
          cache: false
    outs:
      - plots/rollouts/${item.task}/${item.method}

  evaluate_closed_loop:
    # not in the reference: observe again and re-plan every k steps (the variant's
    # closed_loop_replan_every, else evaluate.closed_loop_replan_every)
    matrix:
      task: ${base.tasks}
      method: ${base.closed_loop}
    cmd: >-
      korol-stage evaluate --task ${item.task} --method ${item.method} --closed-loop
      --model models/${item.task}/${item.method}.pt --controller models/${item.task}/controller.pt
      --out metrics/${item.task}/${item.method}_closed_loop.json
      --videos plots/rollouts/${item.task}/${item.method}_closed_loop
    deps:
      - build/methods/${item.method}.json
      - build/methods/${item.method}.evaluate.json
      - models/${item.task}/${item.method}.pt
      - models/${item.task}/controller.pt
    params: *evaluate_params
    metrics:
      - metrics/${item.task}/${item.method}_closed_loop.json:
          cache: false
    outs:
      - plots/rollouts/${item.task}/${item.method}_closed_loop

  train_multi:
    # one model on the stores of base.multi_tasks together (the paper's K_multi), evaluated per task
    # by evaluate_multi through each task's controller
    foreach: ${base.multi_task}
    do:
      cmd: >-
        korol-stage train-multi --method ${item} --datasets data/datasets
        --out models/multi/${item}.pt --metrics metrics/multi/${item}_train.json --plots plots/train/multi
      deps:
        - stages/train_multi.py
        - build/methods/${item}.json
        - data/datasets
      params:
        - base.seed
        - base.device
        - base.multi_tasks
      metrics:
        - metrics/multi/${item}_train.json:
            cache: false
      outs:
        - models/multi/${item}.pt
        - plots/train/multi/${item}.csv:
            cache: false

  evaluate_multi:
    matrix:
      task: ${base.multi_tasks}
      method: ${base.multi_task}
    cmd: >-
      korol-stage evaluate --task ${item.task} --method ${item.method}
      --model models/multi/${item.method}.pt --controller models/${item.task}/controller.pt
      --expert-runs data/expert_runs/${item.task}.npz
      --out metrics/${item.task}/${item.method}.json --videos plots/rollouts/${item.task}/${item.method}
    deps:
      - data/expert_runs/${item.task}.npz
      - build/methods/${item.method}.json
      - build/methods/${item.method}.evaluate.json
      - models/multi/${item.method}.pt
      - models/${item.task}/controller.pt
    params: *evaluate_params
    metrics:
      - metrics/${item.task}/${item.method}.json:
          cache: false
    outs:
      - plots/rollouts/${item.task}/${item.method}

  probe:
    # linear probe: R^2 of the ground-truth object state from the feature of every variant
    # whose model has a learned image encoder (held-out episodes)
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage probe --task ${item} --models models/${item}
        --dataset data/datasets/${item}.zarr --out metrics/${item}/probe.json
      deps:
        - stages/probe.py
        - stages/common.py
        - korol/evaluation/probe.py
        - korol/methods
        - korol/training/korol.py
        - korol/models/encoder.py
        - korol/data/dct.py
        - models/${item}
        - data/datasets/${item}.zarr
      params:
        - base.methods
        - evaluate.probe_ridge
      metrics:
        - metrics/${item}/probe.json:
            cache: false

  probe_multi:
    # the same probe of each multi-task variant's shared encoder, per task of base.multi_tasks (a
    # variant without an image encoder writes an empty file)
    matrix:
      task: ${base.multi_tasks}
      method: ${base.multi_task}
    cmd: >-
      korol-stage probe --task ${item.task} --multi --method ${item.method} --models models/multi
      --dataset data/datasets/${item.task}.zarr --out metrics/${item.task}/probe_${item.method}.json
    deps:
      - stages/probe.py
      - stages/common.py
      - korol/evaluation/probe.py
      - korol/methods
      - korol/training/korol.py
      - korol/models/encoder.py
      - korol/data/dct.py
      - models/multi/${item.method}.pt
      - data/datasets/${item.task}.zarr
    params:
      - evaluate.probe_ridge
    metrics:
      - metrics/${item.task}/probe_${item.method}.json:
          cache: false

  export_cam:
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage export-cam --task ${item} --models models/${item}
        --dataset data/datasets/${item}.zarr --out plots/cam/${item}
      deps:
        - stages/export_cam.py
        - stages/common.py
        - korol/viz
        - korol/methods
        - korol/models/encoder.py
        - korol/data/dct.py
        - models/${item}
        - data/datasets/${item}.zarr
      params:
        - base.methods
        - base.device
        - export_cam
      outs:
        # one folder per variant with an image encoder: strip.png, episode.gif, cam.json (in git
        # but the GIF)
        - plots/cam/${item}:
            cache: false

  report:
    cmd: >-
      korol-stage report --metrics metrics --out reports --chart plots/report/success.png
      --curves plots/train --loss-chart plots/report/loss.png
    deps:
      - stages/report.py
      - korol/evaluation/report.py
      - metrics
      - plots/train
    params:
      - base.tasks
      - base.methods
      - base.closed_loop
      - base.multi_task
      - base.multi_tasks
    outs:
      - reports/results.md:
          cache: false
      - reports/results.csv:
          cache: false
    plots:
      - plots/report/success.png:
          cache: false
      - plots/report/loss.png:
          cache: false
