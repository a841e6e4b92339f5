"""The shared core of the trainers: data, networks, configs, metrics, checkpoints, the training loop,
evaluation, the policy wrapper and the method registry. It never imports ``trainers.methods``
(the registry names method modules as lazily resolved entry points)."""
