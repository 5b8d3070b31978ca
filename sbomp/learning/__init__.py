"""The learned heuristic h_ML (Ajanovic et al. 2018, "Safe learning-based optimal motion
planning for automated driving"), finished and made to pay for itself.

Modules, bottom up:

* :mod:`~sbomp.learning.representation` -- the situation grid (lane x s x t in physical units,
  cells marked by type) and the node's virtual obstacle; :func:`plot_situation`;
* :mod:`~sbomp.learning.features` -- node features: the grid seen from the virtual obstacle,
  plus the anchor's own-lane walks (real feasible plans, hence upper bounds on h_* and
  certificates of h_* = h_A);
* :mod:`~sbomp.learning.dataset` -- datasets (paper mode: Algorithm 1, exhaustive search and
  branch labels; exact mode: the oracle h_*), HDF5 shards, manifest, parallel and resumable;
* :mod:`~sbomp.learning.model` -- the MLP per anchor: excess over the anchor and a dead-end
  logit;
* :mod:`~sbomp.learning.train` -- ``sbomp train``;
* :mod:`~sbomp.learning.heuristic` -- h_ML in the search, clamped to [h_A, eps h_A]
  (:func:`plan_with_learned_heuristic`, used by ``sbomp plan --heuristic ml``);
* :mod:`~sbomp.learning.rollout` -- the learned rollout: a first plan from the start,
  following the model's unclamped estimates, that settles the instance or seeds the search;
* :mod:`~sbomp.learning.cli` -- the ``dataset`` and ``train`` subcommands.

Importing the package registers h_ML as the planner's ``ml`` strategy
(:mod:`sbomp.registry`: the planner, a lower layer, does not import this package).

The shipped checkpoint ``sbomp/data/h_ml.pt`` (and its JSON twin ``h_ml.json``, which the
planner reads) is reproduced by (about 6 minutes on 2 cores: 4 to generate, 2 to train)::

    sbomp dataset generate --scenarios 1500 --seed 1 --mode exact --workers 2 --out data/h_ml
    sbomp train data/h_ml --out sbomp/data/h_ml.pt
"""

from typing import Any

from sbomp.learning.representation import RepresentationConfig
from sbomp.registry import register_strategy


def plan_ml(inst: Any, **options: Any) -> Any:
    """The ``ml`` strategy of :mod:`sbomp.registry`:
    :func:`sbomp.learning.heuristic.plan_with_learned_heuristic` (imported on the first plan,
    so that importing the package stays cheap)."""
    from sbomp.learning.heuristic import plan_with_learned_heuristic

    return plan_with_learned_heuristic(inst, **options)


register_strategy("ml", plan_ml)

__all__ = ["RepresentationConfig", "plan_ml"]
