defaults:
  - sweep_schema
  - _self_
# energy sweep of the run's model (paper Fig. stepdown); enable with sweep.enabled=true
enabled: false
energies_J: [1860, 1000, 1200, 1400, 1600, 1800, 2000, 2200, 2400, 2600, 2800, 3000, 3200, 3400, 3600, 3800, 4000, 4200, 4400, 4600, 4800, 5000, 5200, 5400, 5600, 5800, 6000, 6200, 6400, 6600, 6800, 7000, 7200]
eta_deg: 7.5        # noise level of the swept robust sets
mode: one_step
speeds_mps: [3.2, 5.8, 10.8]   # forward-velocity isolines drawn in the figure
