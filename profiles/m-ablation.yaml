description: >-
  The paper's M ablation (door, 100 epochs, K refitted every M = 1, 10, 20, 50, 100 epochs or
  never: 80.4, 87.2, 96.2, 99.9, 99.9, 0%) on the reference schedule at the 10-demo CPU scale of
  paper-10. refit_offset 0 here: K is refitted after 100 completed epochs when M divides 100, so
  M = 100 refits once, at the end, where M = infinity (refit_every 0) never refits.
seeds: [0]
params:
  base:
    tasks: [door]
    methods: [korol-reference, mean-plan, nearest-demo]
    closed_loop: []
    multi_task: []
    multi_tasks: []
  generate_demos:
    num_demos: 12
  evaluate:
    cases: 200
  methods:
    korol-reference:
      epochs: 100
      refit_offset: 0
sweep:
  methods.korol-reference.refit_every: [1, 10, 20, 50, 100, 0]
# the paper's M ablation table (door, 100 epochs), beside each swept row of the report
paper: {1: 80.4, 10: 87.2, 20: 96.2, 50: 99.9, 100: 99.9, 0: 0}
