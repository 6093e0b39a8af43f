# The pipeline of ../shared/DESIGN.md "Data flow", one stage per `korol-stage` command.
# Tasks and method variants come from params.yaml (base.tasks, base.methods, methods).
# The data stages (generate_demos, build_dataset, train_controller, expert_runs, method_code) are in
# pipelines/data/dvc.yaml and the probes in pipelines/probe/dvc.yaml, each with its own dvc.lock:
# DVC rewrites the whole lock file of a stage's dvc.yaml after every stage (2.0-2.5 s at this
# file's 232 KB when it held them all). The stages here depend on their outputs, so `dvc repro`
# runs them too.
stages:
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

  evaluate_disturbed:
    # not in the paper: each case's object or goal moved once (korol/tasks/disturbance.py); the
    # planner open loop, re-planning every k steps and event-triggered (the trigger calibrated on
    # the training store), with and without the move, beside the expert under the same move
    matrix:
      task: ${base.tasks}
      method: ${base.disturbed}
    cmd: >-
      korol-stage evaluate-disturbed --task ${item.task} --method ${item.method}
      --model models/${item.task}/${item.method}.pt --controller models/${item.task}/controller.pt
      --dataset data/datasets/${item.task}.zarr --expert-runs data/expert_runs/${item.task}.npz
      --out metrics/${item.task}/${item.method}_disturbed.json
      --videos plots/rollouts/${item.task}/${item.method}_disturbed
    deps:
      - build/methods/${item.method}.json
      - build/methods/${item.method}.evaluate.json
      - models/${item.task}/${item.method}.pt
      - models/${item.task}/controller.pt
      - data/datasets/${item.task}.zarr
      - data/expert_runs/${item.task}.npz
    params: *evaluate_params
    metrics:
      - metrics/${item.task}/${item.method}_disturbed.json:
          cache: false
    outs:
      - plots/rollouts/${item.task}/${item.method}_disturbed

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

  export_cam:
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage export-cam --task ${item} --models models/${item}
        --dataset data/datasets/${item}.zarr --demos data/demos/${item} --out plots/cam/${item}
      deps:
        - stages/export_cam.py
        - stages/common.py
        - korol/viz
        - korol/methods
        - korol/models/encoder.py
        - korol/data/dct.py
        - korol/tasks          # the demo's replay that labels the scene's parts (cam.json)
        - models/${item}
        - data/datasets/${item}.zarr
        - data/demos/${item}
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
      - korol/reporting
      - metrics
      - plots/train
    params:
      - base.tasks
      - base.methods
      - base.closed_loop
      - base.disturbed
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
