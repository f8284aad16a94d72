"""The bid networks: NAM, LSTM, Set Transformer and the Set-Transformer+LSTM hybrid.

Every network maps features ``x`` of shape ``(B, N, F)`` (``B`` agent views,
``N`` tasks, padded) with a mask ``real`` of shape ``(B, N)`` to one output
per task, ``(B, N)``, and a recurrent state (``None`` for feed-forward nets)::

    g, state = net(x, real, state)

The last layer of every network starts at zero, so an untrained network
outputs 0 everywhere: a residual bidder then bids exactly the classic bid.

Load gate (optional, every architecture): with ``load_gate=(lo, hi)`` the
output is multiplied by ``clip((lf - lo) / (hi - lo), 0, 1)``, where ``lf``
is the ``load_factor`` feature ``N_t / (N_u L_t)``. Where capacity does not
bind (``lf <= lo``) the correction is exactly 0, so a residual bidder bids
exactly the classic warped bid there, whatever the weights; above ``hi`` the
network's correction is used in full. The gate has no weights: it is part of
the architecture, stored in the model's ``net_config``.

Layout gate (optional, networks reading ``phi-v6``): with
``layout_gate=(threshold, factor)`` the output is multiplied by ``factor`` on
a world whose tasks are clumped, ``task_clumping`` (their Clark-Evans ratio,
the same for every agent) below ``threshold``, and used in full elsewhere.
Every agent reads the same ratio, so the team agrees on the factor. Like the
load gate it has no weights and is stored in ``net_config``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

__all__ = [
    "ARCHITECTURES",
    "LOAD_FACTOR_COLUMN",
    "SIZE_LIMITS",
    "TASK_CLUMPING_COLUMN",
    "BidNet",
    "HybridNet",
    "LstmNet",
    "NamNet",
    "SetTransformerNet",
    "build_net",
    "check_net_config",
    "load_gate_factor",
]

#: the column of ``load_factor`` in every observation version (the first columns
#: of every version are ``FEATURES``, in order)
LOAD_FACTOR_COLUMN = 6
#: the column of ``task_clumping`` in ``phi-v6``, which the layout gate reads
TASK_CLUMPING_COLUMN = 26

State = tuple[Tensor, Tensor] | None


class BidNet(nn.Module):
    """Base class: ``forward(x, real, state) -> (g, state)``.

    Attributes
    ----------
    recurrent : bool
        Whether the network carries a state from one call to the next.
    arch : str
        The architecture name (a key of :data:`ARCHITECTURES`).
    config : dict
        Constructor arguments, stored with trained weights.
    """

    recurrent = False
    arch = "base"

    def __init__(self, load_gate: Sequence[float] | None = None,
                 layout_gate: Sequence[float] | None = None, **config: Any) -> None:  # fmt: skip
        super().__init__()
        self.config = dict(config)
        self.load_gate: tuple[float, float] | None = None
        self.layout_gate: tuple[float, float] | None = None
        if load_gate is not None:
            lo, hi = (float(v) for v in load_gate)
            self.load_gate = (lo, hi)
            self.config["load_gate"] = [lo, hi]
        if layout_gate is not None:
            threshold, factor = (float(v) for v in layout_gate)
            self.layout_gate = (threshold, factor)
            self.config["layout_gate"] = [threshold, factor]

    def initial_state(self, batch: int, n_tasks: int) -> State:
        """The state before the first call (``None`` for feed-forward nets)."""
        return None

    def correction(self, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        """The network's own output ``(B, N)`` (0 on padding) and its new state."""
        raise NotImplementedError

    def forward(self, x: Tensor, real: Tensor, state: State = None) -> tuple[Tensor, State]:
        """``(B, N, F) -> (B, N)`` and the new state: the correction, times the gates."""
        g, new = self.correction(x, real, state)
        if self.load_gate is not None:
            g = g * load_gate_factor(x[..., LOAD_FACTOR_COLUMN], self.load_gate)
        if self.layout_gate is not None:
            threshold, factor = self.layout_gate
            clumped = x[..., TASK_CLUMPING_COLUMN] < threshold
            g = torch.where(clumped, g * factor, g)
        return g, new


def load_gate_factor(load_factor: Tensor, gate: tuple[float, float]) -> Tensor:
    """``clip((lf - lo) / (hi - lo), 0, 1)``: 0 where capacity does not bind, 1 where it does."""
    lo, hi = gate
    return ((load_factor - lo) / (hi - lo)).clamp(0.0, 1.0)


def _zero(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def _mlp(n_in: int, hidden: int, n_out: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    mods.append(_zero(nn.Linear(width, n_out)))
    return nn.Sequential(*mods)


class NamNet(BidNet):
    """Neural Additive Model: one small network per feature, outputs summed.

    ``g(x) = b + sum_f h_f(x_f)``. :meth:`contributions` returns the
    per-feature terms ``h_f(x_f)`` to read out or plot.

    Parameters
    ----------
    n_features : int
        ``F``.
    hidden : int
        Units per layer of each feature network.
    unit : {'relu', 'exu'}
        First-layer units: ReLU, or ExU (``relu(exp(w) * (x - b))``, Agarwal
        et al. 2021), which fits sharper shape functions.
    """

    arch = "nam"

    def __init__(self, n_features: int, hidden: int = 16, unit: str = "relu",
                 load_gate: Sequence[float] | None = None,
                 layout_gate: Sequence[float] | None = None) -> None:  # fmt: skip
        super().__init__(load_gate, layout_gate, n_features=n_features, hidden=hidden, unit=unit)
        if unit not in ("relu", "exu"):
            raise ValueError(f"unit must be 'relu' or 'exu', got {unit!r}")
        self.unit = unit
        f, h = n_features, hidden
        self.w1 = nn.Parameter(torch.empty(f, h))
        self.b1 = nn.Parameter(torch.empty(f, h))
        self.w2 = nn.Parameter(torch.empty(f, h, h))
        self.b2 = nn.Parameter(torch.zeros(f, h))
        self.w3 = nn.Parameter(torch.zeros(f, h))  # zero: the untrained model outputs 0
        self.bias = nn.Parameter(torch.zeros(()))
        with torch.no_grad():
            if unit == "exu":
                self.w1.normal_(1.0, 0.5)
                self.b1.normal_(0.0, 0.5)
            else:
                self.w1.normal_(0.0, 1.0)
                self.b1.uniform_(-1.0, 1.0)
            nn.init.kaiming_uniform_(self.w2.view(f * h, h))

    def contributions(self, x: Tensor) -> Tensor:
        """Per-feature terms ``h_f(x_f)``, shape ``(..., F)``."""
        if self.unit == "exu":
            h = torch.relu(torch.exp(self.w1) * (x.unsqueeze(-1) - self.b1)).clamp(max=1.0)
        else:
            h = torch.relu(x.unsqueeze(-1) * self.w1 + self.b1)
        h = torch.relu(torch.einsum("...fh,fhk->...fk", h, self.w2) + self.b2)
        return (h * self.w3).sum(-1)

    def correction(self, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        g = self.contributions(x).sum(-1) + self.bias
        return g.masked_fill(~real, 0.0), None


class LstmNet(BidNet):
    """A hidden state per (agent, task), carried from call to call, then an MLP head.

    Each call encodes the features, advances an LSTM cell per task, and reads
    the bid correction from the new hidden state and the features.

    Parameters
    ----------
    n_features : int
    hidden : int
        Width of the encoder, the LSTM state and the head.
    """

    recurrent = True
    arch = "lstm"

    def __init__(self, n_features: int, hidden: int = 64,
                 load_gate: Sequence[float] | None = None,
                 layout_gate: Sequence[float] | None = None) -> None:  # fmt: skip
        super().__init__(load_gate, layout_gate, n_features=n_features, hidden=hidden)
        self.hidden = hidden
        self.encode = nn.Sequential(nn.Linear(n_features, hidden), nn.ReLU())
        self.cell = nn.LSTMCell(hidden, hidden)
        self.head = _mlp(hidden + n_features, hidden, 1, layers=1)

    def initial_state(self, batch: int, n_tasks: int) -> State:
        zeros = torch.zeros(batch, n_tasks, self.hidden)
        return zeros, zeros.clone()

    def step(self, e: Tensor, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        """Advance the cell on encoded inputs ``e`` ``(B, N, H)``."""
        b, n, _ = e.shape
        if state is None:
            state = self.initial_state(b, n)
        flat = (state[0].reshape(b * n, -1), state[1].reshape(b * n, -1))
        h, c = self.cell(e.reshape(b * n, -1), flat)
        h, c = h.view(b, n, -1), c.view(b, n, -1)
        g = self.head(torch.cat([h, x], dim=-1)).squeeze(-1)
        return g.masked_fill(~real, 0.0), (h, c)

    def correction(self, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        return self.step(self.encode(x), x, real, state)


class _SetBlock(nn.Module):
    """Pre-norm multi-head self-attention over the tasks plus a feed-forward (SAB)."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(width)
        self.ff = nn.Sequential(nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, h: Tensor, pad: Tensor) -> Tensor:
        a = self.norm1(h)
        h = h + self.attn(a, a, a, key_padding_mask=pad, need_weights=False)[0]
        return h + self.ff(self.norm2(h))


class _InducedBlock(nn.Module):
    """ISAB: attention through ``m`` inducing points, ``O(N m)`` instead of ``O(N^2)``."""

    def __init__(self, width: int, heads: int, inducing: int) -> None:
        super().__init__()
        self.points = nn.Parameter(torch.randn(1, inducing, width) * 0.1)
        self.norm_q = nn.LayerNorm(width)
        self.norm_h = nn.LayerNorm(width)
        self.pool = nn.MultiheadAttention(width, heads, batch_first=True)
        self.back = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(width)
        self.ff = nn.Sequential(nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, h: Tensor, pad: Tensor) -> Tensor:
        a = self.norm_h(h)
        q = self.norm_q(self.points.expand(h.shape[0], -1, -1))
        summary = self.pool(q, a, a, key_padding_mask=pad, need_weights=False)[0]
        h = h + self.back(a, summary, summary, need_weights=False)[0]
        return h + self.ff(self.norm2(h))


class SetTransformerNet(BidNet):
    """Attention across the tasks of one agent's view (SAB or ISAB blocks).

    Parameters
    ----------
    n_features : int
    hidden : int
        Model width.
    heads : int
        Attention heads.
    blocks : int
        Attention blocks.
    inducing : int
        Inducing points per block (ISAB); 0 for full self-attention (SAB).
    """

    arch = "set_transformer"

    def __init__(
        self, n_features: int, hidden: int = 64, heads: int = 4, blocks: int = 2,
        inducing: int = 0, load_gate: Sequence[float] | None = None,
        layout_gate: Sequence[float] | None = None,
    ) -> None:  # fmt: skip
        super().__init__(
            load_gate, layout_gate, n_features=n_features, hidden=hidden, heads=heads,
            blocks=blocks, inducing=inducing,
        )  # fmt: skip
        self.embed = nn.Linear(n_features, hidden)
        self.blocks = nn.ModuleList(
            _InducedBlock(hidden, heads, inducing) if inducing else _SetBlock(hidden, heads)
            for _ in range(blocks)
        )
        self.norm = nn.LayerNorm(hidden)
        self.head = _mlp(hidden + n_features, hidden, 1, layers=1)

    def encode(self, x: Tensor, real: Tensor) -> Tensor:
        """Contextual task embeddings ``(B, N, H)``."""
        pad = ~real
        # a view with no real task would make attention all-masked (nan): unmask its padding
        empty = pad.all(dim=1, keepdim=True)
        pad = pad & ~empty
        h = self.embed(x)
        for block in self.blocks:
            h = block(h, pad)
        return self.norm(h)

    def correction(self, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        g = self.head(torch.cat([self.encode(x, real), x], dim=-1)).squeeze(-1)
        return g.masked_fill(~real, 0.0), None


class HybridNet(BidNet):
    """A Set Transformer encoder followed by the per-task LSTM of :class:`LstmNet`."""

    recurrent = True
    arch = "hybrid"

    def __init__(
        self, n_features: int, hidden: int = 64, heads: int = 4, blocks: int = 2,
        inducing: int = 0, load_gate: Sequence[float] | None = None,
        layout_gate: Sequence[float] | None = None,
    ) -> None:  # fmt: skip
        super().__init__(
            load_gate, layout_gate, n_features=n_features, hidden=hidden, heads=heads,
            blocks=blocks, inducing=inducing,
        )  # fmt: skip
        self.encoder = SetTransformerNet(n_features, hidden, heads, blocks, inducing)
        self.lstm = LstmNet(n_features, hidden)
        del self.encoder.head  # only the encoder is used

    def initial_state(self, batch: int, n_tasks: int) -> State:
        return self.lstm.initial_state(batch, n_tasks)

    def correction(self, x: Tensor, real: Tensor, state: State) -> tuple[Tensor, State]:
        return self.lstm.step(self.encoder.encode(x, real), x, real, state)


ARCHITECTURES: dict[str, type[BidNet]] = {
    "nam": NamNet,
    "lstm": LstmNet,
    "set_transformer": SetTransformerNet,
    "hybrid": HybridNet,
}


#: the most each size of a network may be: a record or config asking for more is
#: refused before anything is allocated (the largest allowed network has about 25
#: million parameters, 100 MB)
SIZE_LIMITS: dict[str, int] = {
    "n_features": 256,
    "hidden": 512,
    "heads": 16,
    "blocks": 8,
    "inducing": 256,
}
#: the least each size may be
_SIZE_MIN = {"n_features": 1, "hidden": 1, "heads": 1, "blocks": 1, "inducing": 0}
_SIZES = {
    "nam": ("hidden",),
    "lstm": ("hidden",),
    "set_transformer": ("hidden", "heads", "blocks", "inducing"),
    "hybrid": ("hidden", "heads", "blocks", "inducing"),
}
_UNITS = ("relu", "exu")


def check_net_config(arch: str, n_features: int, sizes: dict[str, Any]) -> dict[str, Any]:
    """Check a network's architecture and sizes against :data:`SIZE_LIMITS`.

    Nothing is built: a config that would allocate gigabytes, or that torch
    would refuse with an assertion, is refused here with the field named.

    Parameters
    ----------
    arch : str
        A key of :data:`ARCHITECTURES`.
    n_features : int
        ``F``.
    sizes : dict
        The constructor's other arguments (``hidden``, ``heads``, ...).

    Returns
    -------
    dict
        ``sizes`` (a copy).

    Raises
    ------
    ValueError
        Naming the field: an unknown architecture or size, a size that is not
        an integer or lies outside its limits, ``heads`` not dividing
        ``hidden``, an unknown ``unit``, a ``load_gate`` that is not two
        load factors ``0 <= lo < hi <= 1``, or a ``layout_gate`` that is not a
        positive threshold and a factor in ``[0, 1]`` on a network reading at
        least ``phi-v6``'s columns.
    """
    if not isinstance(arch, str) or arch not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {arch!r}; known: {', '.join(ARCHITECTURES)}")
    allowed = _SIZES[arch] + (("unit",) if arch == "nam" else ()) + ("load_gate", "layout_gate")
    unknown = sorted(set(sizes) - set(allowed))
    if unknown:
        raise ValueError(
            f"{arch} takes no size {', '.join(map(repr, unknown))}; it takes {', '.join(allowed)}"
        )
    for key, value in (
        ("n_features", n_features),
        *((k, sizes[k]) for k in _SIZES[arch] if k in sizes),
    ):
        lo, hi = _SIZE_MIN[key], SIZE_LIMITS[key]
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{key} must be an integer, got {value!r}")
        if not lo <= value <= hi:
            raise ValueError(f"{key} must be between {lo} and {hi}, got {value}")
    if sizes.get("load_gate") is not None:
        _check_load_gate(sizes["load_gate"])
    if sizes.get("layout_gate") is not None:
        _check_layout_gate(sizes["layout_gate"], n_features)
    if "unit" in sizes and sizes["unit"] not in _UNITS:
        raise ValueError(f"unit must be 'relu' or 'exu', got {sizes['unit']!r}")
    if arch in ("set_transformer", "hybrid"):
        hidden, heads = sizes.get("hidden", 64), sizes.get("heads", 4)
        if hidden % heads:
            raise ValueError(f"heads ({heads}) must divide hidden ({hidden})")
    return dict(sizes)


def _check_load_gate(gate: Any) -> None:
    """``gate`` is two real numbers ``lo < hi`` in ``[0, 1]`` (load factors)."""
    ok = (
        isinstance(gate, (list, tuple))
        and len(gate) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in gate)
    )
    if not ok or not 0.0 <= gate[0] < gate[1] <= 1.0:
        raise ValueError(
            f"load_gate must be two load factors [lo, hi] with 0 <= lo < hi <= 1, got {gate!r}"
        )


def _check_layout_gate(gate: Any, n_features: int) -> None:
    """``gate`` is a threshold ``> 0`` and a factor in ``[0, 1]``, on a network wide
    enough to read ``task_clumping``."""
    ok = (
        isinstance(gate, (list, tuple))
        and len(gate) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in gate)
    )
    if not ok or not (0.0 < gate[0] < float("inf") and 0.0 <= gate[1] <= 1.0):
        raise ValueError(
            "layout_gate must be [threshold, factor], a task_clumping threshold > 0 and a "
            f"factor in [0, 1], got {gate!r}"
        )
    if n_features <= TASK_CLUMPING_COLUMN:
        raise ValueError(
            f"layout_gate reads task_clumping, column {TASK_CLUMPING_COLUMN} of phi-v6; this "
            f"network reads {n_features} features"
        )


def build_net(arch: str, n_features: int, **sizes: Any) -> BidNet:
    """A network of architecture ``arch`` (a key of :data:`ARCHITECTURES`).

    Raises
    ------
    ValueError
        For an unknown architecture, naming the known ones, or sizes that
        :func:`check_net_config` refuses.
    """
    check_net_config(arch, n_features, sizes)
    return ARCHITECTURES[arch](n_features, **sizes)
