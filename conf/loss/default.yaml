# The paper's loss (schema: cramp.objectives.LossConfig): L_total = L_pi + L_value + L_block +
# L_valid (Paper eq. 6) plus imitation on demonstration rows; weights are unitless factors.
policy_coeff: 1.0             # weight (>= 0) of -log pi(a_t|o_t) A_t (Paper eq. 3)
entropy_coeff: 0.01           # weight (>= 0): epsilon of the entropy bonus inside L_pi (PRIMAL's 0.01)
critic_coeff: 1.0             # weight (>= 0) of (V(o_t) - R_t)^2 (Paper eq. 2)
valid_coeff: 1.0              # weight (>= 0) of the action-validity BCE
blocking_coeff: 1.0           # weight (>= 0) of the blocking BCE (Paper eq. 5)
imitation_coeff: 1.0          # weight (>= 0) of the cross-entropy to the expert's action (Paper III-C)
imitation_ranking: 0.0        # share in [0, 1) of the imitation target given to the BFS cost-to-go ranking (needs env.heuristic_channels)
value_estimator: nstep        # nstep (Paper eq. 4, TD(1) to the segment end) | gae | td_lambda
gamma: 0.95                   # discount per step, in [0, 1] (PRIMAL's)
lmbda: 0.95                   # lambda in [0, 1] of gae / td_lambda
normalize_advantage: false    # switch: standardise advantages over the RL rows of each minibatch
