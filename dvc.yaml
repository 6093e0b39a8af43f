# The pipeline of ../shared/DESIGN.md "Data flow", one stage per `korol-stage` command.
# Stages not built yet exit with "not implemented yet"; later issues replace them.
stages:
  generate_demos:
    foreach: ${base.tasks}
    do:
      cmd: korol-stage generate-demos --task ${item} --out data/demos/${item}
      deps: [stages/generate_demos.py, korol/config.py]
      params: [base.seed, generate_demos]
      outs:
        - data/demos/${item}

  build_dataset:
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage build-dataset --task ${item}
        --demos data/demos/${item} --out data/datasets/${item}.zarr
      deps:
        - stages/build_dataset.py
        - data/demos/${item}
      params: [build_dataset]
      outs:
        - data/datasets/${item}.zarr

  train_controller:
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage train-controller --task ${item}
        --dataset data/datasets/${item}.zarr --out models/${item}/controller.pt
      deps:
        - stages/train_controller.py
        - data/datasets/${item}.zarr
      params: [base.seed, train_controller]
      outs:
        - models/${item}/controller.pt

  train:
    matrix:
      task: ${base.tasks}
      method: [kodex, korol]
    cmd: >-
      korol-stage train --task ${item.task} --method ${item.method}
      --dataset data/datasets/${item.task}.zarr --out models/${item.task}/${item.method}.pt
    deps:
      - stages/train.py
      - data/datasets/${item.task}.zarr
    params: [base.seed, train]
    outs:
      - models/${item.task}/${item.method}.pt
    plots:
      - plots/train/${item.task}/${item.method}.csv:
          cache: false

  evaluate:
    matrix:
      task: ${base.tasks}
      method: [kodex, korol]
    cmd: >-
      korol-stage evaluate --task ${item.task} --method ${item.method}
      --model models/${item.task}/${item.method}.pt --controller models/${item.task}/controller.pt
      --out metrics/${item.task}/${item.method}.json
    deps:
      - stages/evaluate.py
      - models/${item.task}/${item.method}.pt
      - models/${item.task}/controller.pt
    params: [base.seed, evaluate]
    metrics:
      - metrics/${item.task}/${item.method}.json:
          cache: false

  export_cam:
    foreach: ${base.tasks}
    do:
      cmd: >-
        korol-stage export-cam --task ${item} --model models/${item}/korol.pt
        --dataset data/datasets/${item}.zarr --out plots/cam/${item}
      deps:
        - stages/export_cam.py
        - models/${item}/korol.pt
        - data/datasets/${item}.zarr
      params: [export_cam]
      outs:
        - plots/cam/${item}

plots:
  - train_loss:
      template: linear
      x: epoch
      y:
        plots/train/door/korol.csv: [train_loss, val_loss]
