defaults:
  - sim_schema
  - _self_
dt: 0.05          # control period of the letter, s
substeps: 1       # RK4 steps per control period
method: rk4       # rk4 | euler
dtype: float32    # float32 | float64
device: cpu       # cpu | cuda | cuda:N
compile: false    # torch.compile the closed-loop step (pays off for large batches)
check_finite: true # stop at the step that makes a NaN/inf state, with one line (false: benchmarks only)
