# the monoped's 160,000-point fitness grid as 10 x 10 states x 40 x 40 actions (the paper
# gives the count, not the split; 20^4 is the other reading): grid_split=states10_actions40
y: 10
xdot: 10
alpha: 40
lambda: 40
