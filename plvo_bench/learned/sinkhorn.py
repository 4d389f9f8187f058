"""Optimal matching layer (paper Eq. 3-5): bilinear affinity, dustbin, log-space Sinkhorn.

Affinity S_ij = h_i^A^T E h_j^B / delta with E learnable (initialised to the identity)
and delta a temperature (initialised to sqrt(d) or to ``temperature_init``, optionally
learnable). The score matrix
is augmented with one learnable dustbin row/column and normalised by Sinkhorn in log
space with SuperGlue's marginals: each of the M rows carries 1/(M+N) and the dustbin row
N/(M+N) (columns likewise), and the result is shifted by log(M+N) so that real rows and
columns of exp(log P) sum to 1.
"""

from __future__ import annotations

import math

import torch
from torch import nn

# Sinkhorn iterations of the matching layer: the network default, with which the shipped
# weights were trained (learned/configs/train_cpu.toml) — training needs a good gradient,
# not a converged transport plan. Matching with trained weights uses fewer
# (checkpoint.INFERENCE_SINKHORN_ITERS); the GPU schedule more (train_gpu.toml).
SINKHORN_ITERS = 20


def log_sinkhorn(Z: torch.Tensor, log_mu: torch.Tensor, log_nu: torch.Tensor, iters: int) -> torch.Tensor:
    """Z (B, M+1, N+1) log-potentials -> Z + u + v with row/col log-marginals mu, nu."""
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(Z + v.unsqueeze(1), dim=2)
        v = log_nu - torch.logsumexp(Z + u.unsqueeze(2), dim=1)
    return Z + u.unsqueeze(2) + v.unsqueeze(1)


# The scaling form takes exp(Z - max Z) of every entry in float32: past this spread of
# the log-potentials an entry could leave float32's normal range (e^-87), so it falls
# back to the log domain. Matching scores seen on the default drive: max Z 28, spread 49.
SCALING_MAX_SPREAD = 80.0
# ... and the scalings a = exp(u), b = exp(v) must stay well inside float32's range (seen:
# 3e-5 to 6e7) for the products K b and K^T a to be exact to rounding.
SCALING_RANGE = (1e-30, 1e30)


def scaling_sinkhorn(Z: torch.Tensor, log_mu: torch.Tensor, log_nu: torch.Tensor, iters: int) -> torch.Tensor | None:
    """The same iterations as :func:`log_sinkhorn` in the scaling form, a = exp(u) and
    b = exp(v): a = mu / (K b), b = nu / (K^T a) with K = exp(Z - max Z). The log-domain
    update spends its time in 2 logsumexp passes (an exp per entry) per iteration; here
    each is one matrix-vector product: ~4x faster at 1024 x 1024 on one CPU thread, and
    the result agrees with the log domain's to float32 rounding (~1e-5 in log P; the
    tests compare them, the VO's matches were identical on all four default drives).
    Returns None where float32 cannot hold it (a spread of Z above
    ``SCALING_MAX_SPREAD``, NaN / inf, a scaling outside ``SCALING_RANGE``): the caller
    then runs the log domain."""
    c = Z.amax(dim=(1, 2), keepdim=True)
    spread = c - Z.amin(dim=(1, 2), keepdim=True)  # NaN or inf anywhere in Z: not finite
    if not bool(torch.isfinite(spread).all()) or float(spread.max()) > SCALING_MAX_SPREAD:
        return None
    K = (Z - c).exp()
    mu, nu = log_mu.exp(), log_nu.exp()
    b = torch.ones_like(nu)  # v = 0, as log_sinkhorn starts
    a = mu
    for _ in range(iters):
        a = mu / torch.bmm(K, b.unsqueeze(2)).squeeze(2)
        b = nu / torch.bmm(a.unsqueeze(1), K).squeeze(1)
    lo, hi = torch.minimum(a.amin(), b.amin()), torch.maximum(a.amax(), b.amax())
    if not (bool(lo > SCALING_RANGE[0]) and bool(hi < SCALING_RANGE[1])):  # NaN fails too
        return None
    return Z + (a.log() - c[:, :, 0]).unsqueeze(2) + b.log().unsqueeze(1)


def log_optimal_transport(
    scores: torch.Tensor, dustbin: torch.Tensor, iters: int, scaling: bool = False
) -> torch.Tensor:
    """scores (B, M, N) -> log assignment (B, M+1, N+1) (last row/column = dustbin).

    ``scaling``: run the iterations in the scaling form (:func:`scaling_sinkhorn`) when no
    gradient is needed (matching, not training; the log domain otherwise and whenever
    float64 cannot hold the scaling form)."""
    B, M, N = scores.shape
    one = scores.new_tensor(1.0)
    ms, ns = M * one, N * one
    Z = torch.cat(
        [
            torch.cat([scores, dustbin.expand(B, M, 1)], -1),
            torch.cat([dustbin.expand(B, 1, N), dustbin.expand(B, 1, 1)], -1),
        ],
        1,
    )
    norm = -(ms + ns).log()
    log_mu = torch.cat([norm.expand(M), ns.log()[None] + norm]).expand(B, -1)
    log_nu = torch.cat([norm.expand(N), ms.log()[None] + norm]).expand(B, -1)
    if scaling and not (torch.is_grad_enabled() and Z.requires_grad):
        out = scaling_sinkhorn(Z, log_mu, log_nu, iters)
        if out is not None:
            return out - norm
    return log_sinkhorn(Z, log_mu, log_nu, iters) - norm


class OptimalMatching(nn.Module):
    def __init__(
        self,
        dim: int,
        iters: int,
        dustbin_init: float = 1.0,
        learn_temperature: bool = True,
        temperature_init: float | None = None,
        scaling: bool = False,
    ):
        super().__init__()
        self.iters = iters
        self.scaling = scaling  # inference in the scaling form (see log_optimal_transport)
        self.E = nn.Parameter(torch.eye(dim))
        log_delta = torch.tensor(0.5 * math.log(dim) if temperature_init is None else math.log(temperature_init))
        if learn_temperature:
            self.log_delta = nn.Parameter(log_delta)
        else:
            self.register_buffer("log_delta", log_delta)
        self.dustbin = nn.Parameter(torch.tensor(float(dustbin_init)))

    def affinity(self, h0: torch.Tensor, h1: torch.Tensor) -> torch.Tensor:
        return torch.einsum("bmd,de,bne->bmn", h0, self.E, h1) / self.log_delta.exp()

    def forward(self, h0: torch.Tensor, h1: torch.Tensor) -> torch.Tensor:
        return log_optimal_transport(self.affinity(h0, h1), self.dustbin, self.iters, self.scaling)


def mutual_matches(
    log_assignment: torch.Tensor, threshold: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mutual argmax on the inner block, kept when exp(score) > threshold.

    Returns matches0 (B, M), matches1 (B, N) (index or -1) and their scores.
    """
    inner = log_assignment[:, :-1, :-1]
    B, M, N = inner.shape
    if M == 0 or N == 0:
        e0 = inner.new_full((B, M), -1, dtype=torch.long)
        e1 = inner.new_full((B, N), -1, dtype=torch.long)
        return e0, e1, inner.new_zeros((B, M)), inner.new_zeros((B, N))
    max0, idx0 = inner.max(2)
    max1, idx1 = inner.max(1)
    ar0 = torch.arange(M, device=inner.device)[None]
    ar1 = torch.arange(N, device=inner.device)[None]
    mutual0 = ar0 == idx1.gather(1, idx0)
    mutual1 = ar1 == idx0.gather(1, idx1)
    s0 = torch.where(mutual0, max0.exp(), torch.zeros_like(max0))
    valid0 = mutual0 & (s0 > threshold)
    valid1 = mutual1 & valid0.gather(1, idx1)
    s1 = torch.where(valid1, s0.gather(1, idx1), torch.zeros_like(max1))
    m0 = torch.where(valid0, idx0, torch.full_like(idx0, -1))
    m1 = torch.where(valid1, idx1, torch.full_like(idx1, -1))
    return m0, m1, torch.where(valid0, s0, torch.zeros_like(s0)), s1
