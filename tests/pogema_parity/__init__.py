"""Step-for-step parity of cramp's collision systems with POGEMA 1.4 (run in its own venv)."""
