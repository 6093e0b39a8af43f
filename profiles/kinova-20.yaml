description: >-
  The paper's real-robot table (20 cases a task on a Kinova arm), its 20-demo column, in
  our simulated robosuite tasks: 20 training demos (25 generated, 5 held out), KOROL at the
  CPU recipe with the average-pool encoder (methods.korol-average, 64x64), NDP and Diffusion Policy with ground truth at their CPU scales,
  and the trivial references on the same 50 unseen cases of each case distribution. The paper's
  NDP and Diffusion Policy rows stand beside our ground-truth variants (the paper's robot
  baselines are trained as in its simulation). dp-gt trains 1,200-1,400 steps here (20 demos in
  windows of 256, 200 epochs): 35-41 min a task at one thread beside another job, 3-4 min to
  evaluate its 50 cases at one worker (2026-12-21, the AMD EPYC).
seeds: [0]
params:
  base:
    tasks: [toy-relocation, pickup, insertion]
    methods: [korol-average, ndp-gt, dp-gt, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 25          # build_dataset.val_fraction 0.2 keeps 5 for validation: 20 training demos
  evaluate:
    cases: 50           # the default evaluates 25
