# The paper's coefficients with GAE(lambda=0.95) advantages instead of n-step returns.
defaults:
  - default
value_estimator: gae
