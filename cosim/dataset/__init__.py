"""Dataset generation from expert rollouts (generate.py), the privileged expert, manifests and the
comparison of the privileged and full-sensor experts."""
