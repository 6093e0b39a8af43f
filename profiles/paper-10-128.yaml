description: >-
  Door at 10 demos, as paper-10 but at 128x128: KOROL on the reference code's schedule
  (methods.korol-reference, door's preset: RGB-D plus DCT, 201 epochs of one window per demo),
  the same schedule on RGB-D with the CAM network (methods.korol-reference-cam: an 8x8 CAM) and
  mean-plan on the same 200 unseen cases of each case distribution, one training seed. The
  paper trains at 256x256 (profile paper); this measures what the CPU profile's 64 px costs.
seeds: [0]
params:
  base:
    tasks: [door]
    methods: [korol-reference, korol-reference-cam, mean-plan]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 12          # build_dataset.val_fraction 0.2 keeps 2 for validation: 10 training demos
    image_size: 128
  evaluate:
    cases: 200
