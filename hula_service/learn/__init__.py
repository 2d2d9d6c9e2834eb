"""Training: tabular and DQN HULA (and the penalty baseline), each ``train(config) -> Policy``.

The only layer that imports torch (:mod:`~hula_service.learn.dqn`).
"""
