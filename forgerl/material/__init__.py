"""The material side of the pipeline, read by the FE, the surrogate and the controllers alike: the
phenomenological TNM-B1 model (``material``), synthetic flow-stress surfaces (``surface``, ``surface_stats``),
the tabulated yield stress the solvers read (``yield_table``), the paper's fixed profiles (``profiles``) and
the analytic homogeneous Process (``homogeneous``). Nothing here imports ``forgerl.fe``."""
