"""The learned controller's side of safeacc: the gymnasium environment
``safeacc/CarFollowing-v0`` (:mod:`~safeacc.learn.env`) and its vector version on the
batched simulator (:mod:`~safeacc.learn.vec_env`, ``gymnasium.make_vec``), the lead
sources and the train/test split (:mod:`~safeacc.learn.leads`), training
(:mod:`~safeacc.learn.train`) and the study on held-out scenarios
(:mod:`~safeacc.learn.study`).  The environments need gymnasium (the ``[learn]`` or
``[test]`` extra); training and the policy itself need numpy only
(:mod:`safeacc.control.learned`).

``import safeacc`` registers the environment (:mod:`~safeacc.learn.registration`).
"""
