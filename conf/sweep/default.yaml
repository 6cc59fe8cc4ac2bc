# Energy sweep of the run's model (paper Fig. stepdown), enabled with sweep.enabled=true:
# energies_J (1860 and 1000..7200 J in steps of 200), the noise level eta (7.5, degrees of
# alpha; sweep.eta_deg, the earlier name, is accepted) and mode (one_step) of the swept robust
# sets, and the forward-velocity isolines speeds_mps drawn in the figure. Defaults: pipeline/config/schema.py (SweepConfig)
defaults:
  - sweep_schema
  - _self_
