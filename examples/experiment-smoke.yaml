# A few minutes on a laptop CPU: D2C and Default on the swimmer, one seed, tiny budget.
# d2c experiment run examples/experiment-smoke.yaml --out demo-experiment
name: smoke
tasks: [swimmer]
methods: [d2c]        # default is added
seeds: [0]
rounds: 1
designs: 1
rewards: 1
budget: smoke
repeats: 2
crossover: true
trainer: batched
