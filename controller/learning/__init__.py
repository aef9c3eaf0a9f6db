"""The learners of the two games: pure computation, no I/O, no vehicle model in the model-free one.

Where things are (the paper's nominal estimate and the model-free learner share the policy-iteration
frame; ``controller.tracking`` feeds them one tick at a time):

- the learners: :mod:`.learner` (settings, validation, the paper's nominal-estimate ``OnlineLearner``),
  :mod:`.model_free_learner` (``ModelFreeLearner``: no model);
- per tick (what runs at 100 Hz): :mod:`.exploration` (the probing signals), :mod:`.irl_kernels`
  (compiled window accumulation and interpolation), :mod:`.input_lag` (the actuator-lag filter bank),
  :mod:`.sample_clock` (the samples' instants), :mod:`.sample_noise` (second differences of the samples),
  :mod:`.finite`;
- once per window or per iteration (the mathematics): :mod:`.irl` (the paper's Bellman regression),
  :mod:`.model_free` (its model-free weak form), :mod:`.unknown_input` (blocks of an unknown input),
  :mod:`.known_terms` (a rigid body's Euler-angle signals), :mod:`.instruments` (instrumental variables),
  :mod:`.calm_gate`, :mod:`.policy_iteration`, :mod:`.solvers` (R3F2, LS, GD), :mod:`.bases`.
"""
