# The paper's numbers, as korol's reports compare with them (success %). Read by
# korol/reporting/paper.py; ../shared/notes/baselines.md has the paper's tables whole.

# Table 1: success over 200 unseen cases, mean of 5 seeds, [10 demos, 200 demos], by the variant
# that runs each row here.
table_1:
  demos: [10, 200]
  rows:
    bc-gt: {door: [0, 96.1], tool: [0, 49.5], relocation: [0, 48.1], reorientation: [19.4, 67.8]}
    ndp-gt: {door: [5.2, 99.9], tool: [30.2, 96.9], relocation: [1.9, 99.8], reorientation: [21.6, 64.6]}
    dp-gt: {door: [97.5, 100], tool: [99.4, 100], relocation: [59.6, 99.2], reorientation: [83.8, 93.3]}
    kodex: {door: [99.6, 100], tool: [100, 100], relocation: [77.0, 95.6], reorientation: [7.6, 83.6]}
    bc-image: {door: [0, 0], tool: [0, 0], relocation: [0, 0], reorientation: [0, 0]}
    ndp-image: {door: [0, 99.3], tool: [0, 96.2], relocation: [0, 92.7], reorientation: [25.3, 67.7]}
    dp-image: {door: [93.2, 99.9], tool: [97.8, 99.7], relocation: [86.4, 100], reorientation: [31.5, 33.0]}
    korol: {door: [98.6, 99.9], tool: [94.3, 100], relocation: [99.8, 100], reorientation: [55.6, 86.4]}
  # variants that stand for a row of another name: KOROL's recipes all compare with its row
  same_as: {korol-reference: korol, korol-average: korol}

# The real-robot table: successes of 20 cases on a Kinova arm, one run, [20 demos, 50 demos]; the
# reports give 5 x successes in %. Its NDP and Diffusion Policy rows stand beside both
# observations of ours (the paper trains them as in its simulation).
kinova:
  demos: [20, 50]
  cases: 20
  rows:
    korol: {toy-relocation: [20, 20], pickup: [17, 19], insertion: [11, 14]}
    ndp: {toy-relocation: [10, 11], pickup: [0, 0], insertion: [0, 0]}
    dp: {toy-relocation: [0, 13], pickup: [2, 7], insertion: [5, 9]}
  variants: {korol: korol, korol-average: korol, ndp-gt: ndp, ndp-image: ndp, dp-gt: dp, dp-image: dp}

# The multi-tasking table: one K_multi on the four ADROIT tasks, 800 demos, 200 cases per task,
# mean of 5 seeds, by backbone.
multi:
  resnet18: {door: 99.9, tool: 100.0, relocation: 78.2, reorientation: 85.9}
  resnet34: {door: 100.0, tool: 99.9, relocation: 93.8, reorientation: 86.8}
  resnet50: {door: 100.0, tool: 100.0, relocation: 81.3, reorientation: 85.9}
