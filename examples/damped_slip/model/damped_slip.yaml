# A model of one's own: the damped SLIP with a thrust of ../damped_slip.py (see README.md
# beside it).
#   python -m pipeline "hydra.searchpath=[file://DIR]" model=damped_slip grid=20
# with DIR the directory holding damped_slip.py and model/damped_slip.yaml (the pipeline
# puts DIR on the Python path; a module elsewhere needs PYTHONPATH).
# Two action axes, two state axes: the robust stage takes noise boxes, not single angles, and
# the operating-point stage needs a state on this grid; both come from the configs beside
# this one (../robust/damped_slip.yaml, ../operating_point/damped_slip.yaml), chosen here as
# conf/model/monoped.yaml chooses conf/robust/box.yaml.
defaults:
  - override /robust@_global_.robust: damped_slip
  - override /operating_point@_global_.operating_point: damped_slip
  - _self_

name: damped_slip        # = damped_slip.MODEL.name
module: damped_slip      # the module's import path (here: DIR/damped_slip.py)

# The module's defaults (damped_slip.Params, damped_slip.AXES), repeated so that the command
# line can override them as for a built-in model (model.damping=50, model.axes.alpha.n=41);
# a key this file does not list needs ++model.KEY=VALUE.
mass: 80.0               # kg
stiffness: 8200.0        # N/m (lambda times that after the bottom of stance)
damping: 100.0           # N s/m
rest_length: 1.0         # m
gravity: 9.81            # m/s^2
axes:                    # lo, hi in the axis' unit; n: null = the top-level grid
  y: {lo: 0.8, hi: 2.0, n: null}        # apex height, m
  xdot: {lo: 2.0, hi: 8.0, n: null}     # apex forward speed, m/s
  alpha: {lo: 20.0, hi: 45.0, n: null}  # angle of attack from the vertical, deg
  lambda: {lo: 1.0, hi: 2.0, n: null}   # thrust factor (1: no thrust)
