"""Trained policies in numpy, and their artifacts: what the service loads, with no torch.

- :mod:`~hula_service.policies.policy`: the :class:`Policy` interface, the tabular policy, and
  the safe reading of artifact files;
- :mod:`~hula_service.policies.mlp`: the Q/M networks of DQN HULA, answered by a numpy
  forward pass of their weights;
- :mod:`~hula_service.policies.artifact`: loading a policy directory (``policy.json`` +
  ``weights.safetensors``), validated before anything is used.
"""
