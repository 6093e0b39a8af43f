description: >-
  Table 1's 200-demo column for door and tool on a CPU: 200 training demos (250 generated, 50
  held out), KOROL on the reference code's schedule (methods.korol-reference: door 201 epochs,
  tool 251, of one window per demo) at 64x64, KODex and the trivial references on the same 200
  unseen cases of each case distribution. Measured cost on the 2-core AMD CPU of 2026-12-17, from
  KOROL-reference's training at 10 demos (paper-10, seed 1): door 2.6 s an epoch of 10 windows
  (518 s for 201; five frames of each encoded, with DCT channels), so about 3 h for its 40,200 windows; tool
  0.63 s an epoch (159 s for 251), so about 1 h for its 50,200; the paper profile (256 px) is for
  a GPU.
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
