description: >-
  The paper's real-robot table (20 cases a task on a Kinova arm), its 50-demo column, in our
  simulated robosuite tasks: 50 training demos (63 generated, 13 held out), KOROL at the
  CPU recipe with the average-pool encoder (methods.korol-average, 64x64), NDP and Diffusion Policy with ground truth at their CPU scales,
  and the trivial references on the same 50 unseen cases of each case distribution (the default
  profile's Kinova rows train on 40). The paper's NDP and Diffusion Policy rows stand beside our
  ground-truth variants. dp-gt trains 200 epochs in batches of 256 (50 demos): 3,000 steps on
  toy-relocation and insertion (3,700 windows), 102 and 104 min at one thread each, side by side,
  4 min to evaluate 50 cases at one worker; 3,400 on pickup (4,200 windows), 109 min at two
  threads with nothing beside it, on an AMD EPYC that ran it at 3.4 s a step at one thread
  (the other two: about 2.0), 2 min to evaluate at two workers (2026-12-22).
seeds: [0]
params:
  base:
    tasks: [toy-relocation, pickup, insertion]
    methods: [korol-average, ndp-gt, dp-gt, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 63          # build_dataset.val_fraction 0.2 keeps 13 for validation: 50 training demos
  evaluate:
    cases: 50           # the default evaluates 25
