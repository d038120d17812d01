"""mlsh_tools: what is built on the core but is not part of it: rendering a trained hierarchy (videos,
sub-policy pictures; imageio and matplotlib, the ``video`` and ``plots`` extras), plots of a run, and the
flat baselines of the benchmarks."""
