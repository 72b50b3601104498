"""ROS-free algorithms (numpy / torch / opencv / scipy). Never import rclpy here.

Most modules are one step of the pipeline (superquadric fit, mask projection, tactile
restructuring, step grid and gating, the CMLF in ``model/``, the published belief in
``belief/``). Three are shared data rather than algorithms, and live here because every
reader of them does:

- ``phases``: the interaction phases of ``InteractionAction``, for code that must not import
  the message package (sim, bag readers, core, training).
- ``catalog``: the object catalogue, i.e. the simulator's ground truth. The simulator writes
  it into bags, and the episode readers (``episode``, ``bagio.episode_reader``) and the dataset
  builder read it back; ``core`` is the one package all of them import, and ``sim`` depends on
  ``core``, not the other way round.
- ``belief_table``: the text table of the published belief (``mean ± std`` per property and
  step). It is not part of ``belief/`` (which computes the belief); it sits here because
  both ``watch`` (a node) and ``belief_report`` (a tool) print it, and so neither of those
  packages imports the other.
"""
