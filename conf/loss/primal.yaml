# PRIMAL's coefficients (ACNet.py): 0.5 value, 0.5 valid, 0.01 entropy, 0.5 blocking.
policy_coeff: 1.0
entropy_coeff: 0.01
critic_coeff: 0.5
valid_coeff: 0.5
blocking_coeff: 0.5
imitation_coeff: 1.0
imitation_ranking: 0.0
value_estimator: nstep
gamma: 0.95
lmbda: 0.95
normalize_advantage: false
