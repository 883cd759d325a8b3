"""Many runs from one grid file (`cfkit sweep`) and the paper's table and figures from their results (`cfkit report`).

- `grid.py`: the grid file: a dataset (or a recipe to build it), the rows (a strategy and its options, each
  LED-P row paired with its BAS row), the seeds, the held-out rooms; `Sweep.trials()` is every (row, seed, room).
- `runner.py`: each trial an ordinary run directory under `OUT/trials/<id>/` (train, then eval on `Q`), on a
  process pool here (`local`) or on Ray (`ray`); `OUT/results.csv` gets one row per finished or failed trial.
- `report.py`: Table I from `results.csv` alone, with 95 % confidence intervals, the paired statistics of each
  LED-P row over its BAS and the paper's Mann-Whitney test, the generalization table of the held-out rooms and
  argmax against barycenter; Markdown, LaTeX and CSV; `summary.py` reads results.csv into rows with their CIs,
  `figures.py` draws them, `orderings.py` checks the paper's orderings of Table I on them.
"""
