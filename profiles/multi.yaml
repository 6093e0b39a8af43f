description: >-
  The paper's multi-task operator K_multi (one ResNet-18 encoder and one K on the four ADROIT
  tasks; methods.korol-multi, the average-pool encoder) and the reference's multi-task KODex, at
  the CPU scale the default ran them before it was cut to the hour: 50 demos a task (40 training),
  64x64, 25 unseen cases of each case distribution, beside the single-task KOROL and KODex and
  mean-plan on the same stores and cases. train_multi@korol-multi takes 789 s of the 2-core CPU
  (docs/budgets.md).
seeds: [0]
params:
  base:
    tasks: [door, tool, relocation, reorientation]
    methods: [kodex, korol, mean-plan]
    closed_loop: []
    multi_task: [korol-multi, kodex-multi]
    multi_tasks: [door, tool, relocation, reorientation]
  generate_demos:
    num_demos: 50          # build_dataset.val_fraction 0.2 keeps 10 for validation: 40 training demos
  evaluate:
    cases: 25
