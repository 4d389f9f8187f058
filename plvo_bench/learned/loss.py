"""Matching NLL loss (paper's Loss_x): -log P for GT matches and for the dustbin of
unmatched points in either image; ignored points contribute nothing.

Labels follow glue-factory / ``plvo_bench.gt.correspondences``: ``matches0[i]`` = j >= 0
for a positive, -1 (UNMATCHED) for the dustbin, -2 (IGNORE) for unknown.
"""

from __future__ import annotations

import torch

UNMATCHED, IGNORE = -1, -2


def nll_loss(
    log_assignment: torch.Tensor, matches0: torch.Tensor, matches1: torch.Tensor, balance: float | None = None
) -> dict[str, torch.Tensor]:
    """log_assignment (B, M+1, N+1); matches0 (B, M), matches1 (B, N) long.

    ``balance=None``: the paper's sum of all terms divided by their count (a mean, so the
    learning rate does not depend on the number of points). ``balance=w``: glue-factory's
    w * mean(positive terms) + (1 - w) * mean(dustbin terms).
    """
    B, M1, N1 = log_assignment.shape
    M, N = M1 - 1, N1 - 1
    pos = matches0 >= 0
    lp_pos = log_assignment[:, :M, :N].gather(2, matches0.clamp(min=0).unsqueeze(-1)).squeeze(-1)
    pos_terms = -lp_pos[pos]
    un0 = -log_assignment[:, :M, N][matches0 == UNMATCHED]
    un1 = -log_assignment[:, M, :N][matches1 == UNMATCHED]
    neg_terms = torch.cat([un0, un1])
    zero = log_assignment.sum() * 0.0  # keeps the graph when a pair has no labels
    n_pos, n_neg = pos_terms.numel(), neg_terms.numel()
    if balance is None:
        total = (pos_terms.sum() + neg_terms.sum()) / max(n_pos + n_neg, 1) + zero
    else:
        mp = pos_terms.mean() if n_pos else zero
        mn = neg_terms.mean() if n_neg else zero
        total = balance * mp + (1.0 - balance) * mn
    return {
        "total": total,
        "n_pos": torch.tensor(n_pos),
        "n_neg": torch.tensor(n_neg),
        "pos": pos_terms.mean().detach() if n_pos else zero.detach(),
        "neg": neg_terms.mean().detach() if n_neg else zero.detach(),
    }
