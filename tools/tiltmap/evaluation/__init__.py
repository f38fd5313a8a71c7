"""The offline judges: what the pipeline's output is measured against, never used by the stages.

  judge       a run's output against its scene's geometry and the per-beam truth (points, MLS
              coverage and spurious blocks, planes, the grid), the figures and their targets
  truth_grid  the grid the scene says a robot of a given size should get (reachable ground, the band
              over each cell's own ground) and what a sweep could observe of it
  mls_eval    sweep logs made from a scene for the map server's replay, and the ray-consistency
              session (OctoMap's protocol)

The tests (tests/system) and the benchmarks (bench/) use them; a stage that imported one would be
judged by itself."""
