# The paper's coefficients: loss/default.yaml under the name `loss_preset("cramp")` knows.
defaults:
  - default
