# Ablation "w/o crowd reward" (Paper Table II).
defaults:
  - default
reward:
  crowd_enabled: false
