"""Orchestration above the solvers: the solver registry and auto strategy, the --replan modes,
and the paper's Algorithm 4 loop. Everything here calls solvers and the checker."""
