description: >-
  Table 1's 200-demo column for door and tool on a CPU: 200 training demos (250 generated, 50
  held out), KOROL on the reference code's schedule (methods.korol-reference: door 201 epochs,
  tool 251, of one window per demo) at 64x64, KODex and the trivial references on the same 200
  unseen cases of each case distribution. Measured on the 2-core AMD CPU (2026-12-20, seed 0, one
  torch thread beside other jobs): tool's whole experiment 37 min (KOROL-reference's 251 epochs 30
  min, 41.5 images/s); door's 1 h 57 min (2026-12-21: its KOROL-reference encodes 1,000 images an
  epoch, 200 windows of 5 frames with DCT channels, 201 epochs in 1 h 43 min at 37 images/s); the
  paper profile (256 px) is for a GPU.
seeds: [0, 1, 2, 3, 4]
params:
  base:
    tasks: [door, tool]
    methods: [kodex, korol-reference, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 250         # build_dataset.val_fraction 0.2 keeps 50 for validation: 200 training demos
    max_attempts: 500
  evaluate:
    cases: 200
