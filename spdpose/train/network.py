"""DeformNet in PyTorch with the official module names and shapes, and width parameters.

With the default :class:`DeformNetConfig`, ``DeformNet(cfg).state_dict()`` has exactly the keys
and shapes of the authors' released checkpoints (docs/reference.md, "DeformNet layers"), so those load with
``strict=True``. Smaller configurations build the project's lighter models from the same code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 - the usual alias


@dataclass(frozen=True)
class DeformNetConfig:
    """Sizes of a DeformNet. The defaults are the official network's.

    Attributes:
        n_cat: categories (rows of the last assignment / deformation layers per category).
        nv_prior: points per shape prior.
        stem: channels of the backbone's first 7x7 convolution.
        widths: channels of backbone layers 1..4.
        blocks: residual blocks per backbone layer.
        bins: pyramid pooling bins.
        psp_reduction: channels of each pyramid stage (official: widths[3] // len(bins)).
        up: channels after the three upsampling stages.
        psp_out: channels of the per-pixel colour embedding.
        color: instance colour feature width.
        geometry: widths of the instance geometry MLP.
        inst_global: widths of the instance global MLP (last one: global feature size).
        cat_local: widths of the category local MLP.
        cat_global: widths of the category global MLP.
        head: hidden widths of the assignment and deformation heads.
    """

    n_cat: int = 6
    nv_prior: int = 1024
    stem: int = 64
    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    blocks: tuple[int, int, int, int] = (2, 2, 2, 2)
    bins: tuple[int, ...] = (1, 2, 3, 6)
    psp_reduction: int = 128
    up: tuple[int, int, int] = (256, 64, 64)
    psp_out: int = 32
    color: int = 64
    geometry: tuple[int, ...] = (64, 64, 64)
    inst_global: tuple[int, ...] = (128, 1024)
    cat_local: tuple[int, ...] = (64, 64, 64)
    cat_global: tuple[int, ...] = (128, 1024)
    head: tuple[int, int] = (512, 256)

    def to_dict(self) -> dict:
        """Plain dict (for checkpoints and model metadata)."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> DeformNetConfig:
        """Inverse of :meth:`to_dict` (lists become tuples)."""
        return DeformNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: Per backbone layer (1..4): the stride of its first block and the dilation of the blocks after
#: it (the first block of every layer keeps dilation 1, as in the reference).
BACKBONE_PLAN: tuple[tuple[int, int], ...] = ((1, 1), (2, 1), (1, 2), (1, 4))


def has_projection(c_in: int, c_out: int, stride: int) -> bool:
    """Whether a :class:`BasicBlock` has a 1x1 projection shortcut instead of the identity."""
    return stride != 1 or c_in != c_out


class BasicBlock(nn.Module):
    """ResNet basic block without BatchNorm: conv3x3, ReLU, conv3x3, + shortcut, ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation,
                               bias=False)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False))
                           if has_projection(c_in, c_out, stride) else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.relu(self.conv2(self.relu(self.conv1(x))) + shortcut)


class Backbone(nn.Module):
    """ResNet-18-like feature extractor of output stride 8 (layers 3 and 4 dilated)."""

    def __init__(self, cfg: DeformNetConfig):
        super().__init__()
        self.conv1 = nn.Conv2d(3, cfg.stem, 7, 2, padding=3, bias=False)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, padding=1)
        c = cfg.stem
        for k, (width, n, (stride, dilation)) in enumerate(zip(cfg.widths, cfg.blocks,
                                                                BACKBONE_PLAN, strict=True)):
            blocks = [BasicBlock(c, width, stride)]
            blocks += [BasicBlock(width, width, dilation=dilation) for _ in range(n - 1)]
            setattr(self, f"layer{k + 1}", nn.Sequential(*blocks))
            c = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        x = self.maxpool(self.relu(self.conv1(x)))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class PyramidPooling(nn.Module):
    """Pool to each bin size, 1x1 conv + ReLU, upsample back; concatenated after the input."""

    def __init__(self, c_in: int, reduction: int, bins: tuple[int, ...]):
        super().__init__()
        self.stages = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d(b), nn.Conv2d(c_in, reduction, 1, bias=False),
                          nn.ReLU(inplace=True))
            for b in bins
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        size = x.shape[2:]
        pooled = [F.interpolate(s(x), size=size, mode="bilinear", align_corners=True)
                  for s in self.stages]
        return torch.cat([x, *pooled], dim=1)


class Upsample(nn.Module):
    """Bilinear x2 (align_corners), 3x3 conv with bias, PReLU."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.PReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.conv(F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True))


class PSPNet(nn.Module):
    """The colour branch: per-pixel embeddings at the crop's resolution."""

    def __init__(self, cfg: DeformNetConfig):
        super().__init__()
        self.feats = Backbone(cfg)
        self.psp = PyramidPooling(cfg.widths[3], cfg.psp_reduction, cfg.bins)
        self.drop = nn.Dropout2d(p=0.15)
        c = cfg.widths[3] + cfg.psp_reduction * len(cfg.bins)
        self.up_1 = Upsample(c, cfg.up[0])
        self.up_2 = Upsample(cfg.up[0], cfg.up[1])
        self.up_3 = Upsample(cfg.up[1], cfg.up[2])
        self.final = nn.Conv2d(cfg.up[2], cfg.psp_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        p = self.drop(self.up_1(self.psp(self.feats(x))))
        p = self.drop(self.up_2(p))
        return self.final(self.up_3(p))


def _mlp(c_in: int, widths: tuple[int, ...], *, last_relu: bool = True,
         pool: bool = False) -> nn.Sequential:
    """1x1 Conv1d layers with ReLU between (and after the last when ``last_relu``); keys
    ``0, 2, 4, ...`` as in the reference.
    """
    layers: list[nn.Module] = []
    for k, w in enumerate(widths):
        layers.append(nn.Conv1d(c_in, w, 1))
        if last_relu or k < len(widths) - 1:
            layers.append(nn.ReLU())
        c_in = w
    if pool:
        layers.append(nn.AdaptiveAvgPool1d(1))
    return nn.Sequential(*layers)


class DeformNet(nn.Module):
    """Shape prior deformation network (Tian et al., ECCV 2020).

    Args:
        cfg: sizes (default: the official network).
        select_rows: compute only the selected category's rows of the last assignment and
            deformation layers (the same function; about 2.7 GFLOP less per instance at the
            official size). Off: all categories' rows, then the selection, as the reference.
        split_heads: with ``select_rows``, also split the first layer of both heads into its
            per-point part and its global part, the latter computed once per instance as a bias
            (:func:`_split_head`; the same function, 4.3 GFLOP less per instance at the
            official size, 0.54 for the light network).
    """

    def __init__(self, cfg: DeformNetConfig | None = None, select_rows: bool = False,
                 split_heads: bool = True):
        super().__init__()
        cfg = cfg or DeformNetConfig()
        self.cfg = cfg
        self.select_rows = select_rows
        self.split_heads = split_heads
        self.n_cat = cfg.n_cat
        self.psp = PSPNet(cfg)
        self.instance_color = _mlp(cfg.psp_out, (cfg.color,))
        self.instance_geometry = _mlp(3, cfg.geometry)
        local = cfg.geometry[-1] + cfg.color
        self.instance_global = _mlp(local, cfg.inst_global, pool=True)
        self.category_local = _mlp(3, cfg.cat_local)
        self.category_global = _mlp(cfg.cat_local[-1], cfg.cat_global, pool=True)
        # Channel widths of the heads' concatenated inputs, in the reference's order (per-point
        # features, then the two global vectors): the heads' sizes and the split heads' slices.
        self._assign_widths = (local, cfg.inst_global[-1], cfg.cat_global[-1])
        self._deform_widths = (cfg.cat_local[-1], cfg.cat_global[-1], cfg.inst_global[-1])
        self.assignment = _mlp(sum(self._assign_widths), (*cfg.head, cfg.n_cat * cfg.nv_prior),
                               last_relu=False)
        self.deformation = _mlp(sum(self._deform_widths), (*cfg.head, cfg.n_cat * 3),
                                last_relu=False)
        # Small initial deformations, as the reference initialises them.
        nn.init.normal_(self.deformation[-1].weight, 0.0, 1e-4)

    def forward(self, points: torch.Tensor, img: torch.Tensor, choose: torch.Tensor,
                cat_id: torch.Tensor, prior: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Assignment logits (B, n_pts, nv) and prior deformations (B, nv, 3).

        Args:
            points: (B, n_pts, 3) camera-frame metres.
            img: (B, 3, H, W) normalised colour crop.
            choose: (B, n_pts) int64 flat pixel indices into H x W.
            cat_id: (B,) int64 category indices.
            prior: (B, nv, 3) shape priors, NOCS units.
        """
        bs, n_pts = points.shape[0], points.shape[1]
        nv = prior.shape[1]
        geo = self.instance_geometry(points.transpose(1, 2))
        emb = self.psp(img)
        emb = emb.flatten(2)
        emb = torch.gather(emb, 2, choose.unsqueeze(1).expand(-1, emb.shape[1], -1))
        inst_local = torch.cat([geo, self.instance_color(emb)], dim=1)
        inst_global = self.instance_global(inst_local)
        cat_local = self.category_local(prior.transpose(1, 2))
        cat_global = self.category_global(cat_local)
        if self.select_rows and self.split_heads:
            assign = _split_head(self.assignment, inst_local, (inst_global, cat_global),
                                 self._assign_widths, cat_id, self.n_cat, nv)
            deltas = _split_head(self.deformation, cat_local, (cat_global, inst_global),
                                 self._deform_widths, cat_id, self.n_cat, 3)
            return assign, deltas
        assign_feat = torch.cat([inst_local, inst_global.expand(-1, -1, n_pts),
                                 cat_global.expand(-1, -1, n_pts)], dim=1)
        deform_feat = torch.cat([cat_local, cat_global.expand(-1, -1, nv),
                                 inst_global.expand(-1, -1, nv)], dim=1)
        if self.select_rows:
            assign = _selected_rows(self.assignment, assign_feat, cat_id, self.n_cat, nv)
            deltas = _selected_rows(self.deformation, deform_feat, cat_id, self.n_cat, 3)
            return assign.transpose(1, 2), deltas.transpose(1, 2)
        assign = self.assignment(assign_feat).view(bs, self.n_cat, nv, n_pts)
        deltas = self.deformation(deform_feat).view(bs, self.n_cat, 3, nv)
        rows = torch.arange(bs, device=points.device)
        assign = assign[rows, cat_id].transpose(1, 2)
        deltas = deltas[rows, cat_id].transpose(1, 2)
        return assign, deltas


def _selected_rows(head: nn.Sequential, feat: torch.Tensor, cat_id: torch.Tensor, n_cat: int,
                   rows: int) -> torch.Tensor:
    """The head on ``feat`` (B, C, N) with its last 1x1 layer restricted to the block of rows
    of each sample's category: (B, rows, N). Row block c is rows c*rows .. (c+1)*rows - 1, as
    in the reference's view of the full output.
    """
    weight, bias = _category_block(head[-1], cat_id, n_cat, rows)
    return torch.bmm(weight, head[:-1](feat)) + bias.unsqueeze(2)


def _category_block(last: nn.Conv1d, cat_id: torch.Tensor, n_cat: int, rows: int
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Each sample's category block of a last 1x1 layer's rows: weight (B, rows, C) and bias
    (B, rows). Block c is rows c*rows .. (c+1)*rows - 1, as in the reference's view of the full
    output.
    """
    return last.weight.view(n_cat, rows, -1)[cat_id], last.bias.view(n_cat, rows)[cat_id]


def _split_head(head: nn.Sequential, local: torch.Tensor, globals_: tuple[torch.Tensor, ...],
                widths: tuple[int, ...], cat_id: torch.Tensor, n_cat: int, rows: int
                ) -> torch.Tensor:
    """The head on ``[local; g1 repeated; g2 repeated]`` without building that concatenation.

    The first 1x1 layer is linear in its input, so ``W [local; g1; g2] + b`` equals
    ``W_local local + (W_g1 g1 + W_g2 g2 + b)``: the bracket is one vector per instance, added
    as a bias. The last layer keeps only the selected category's block of rows
    (:func:`_category_block`).

    Args:
        head: the reference's head (conv, ReLU, conv, ReLU, conv).
        local: (B, C, N) per-point features (the first C input channels of the head).
        globals_: (B, C_k, 1) global vectors, in the order of the reference's concatenation.
        widths: C, C_1, C_2, ... as Python ints, so that the weight slices are constants of
            an exported graph.

    Returns:
        (B, N, rows), the output's layout: the last product is taken in that order rather
        than transposed afterwards, which would copy a (B, rows, N) array.
    """
    first = head[0]
    weight = first.weight[:, :, 0]
    bias = first.bias[None, :, None]
    c = widths[0]
    for g, n in zip(globals_, widths[1:], strict=True):
        bias = bias + torch.matmul(weight[:, c:c + n], g)
        c += n
    hidden = torch.relu(F.conv1d(local, first.weight[:, :widths[0]]) + bias)
    for layer in head[2:-1]:
        hidden = layer(hidden)
    w, b = _category_block(head[-1], cat_id, n_cat, rows)
    return torch.bmm(hidden.transpose(1, 2), w.transpose(1, 2)) + b[:, None, :]


def reference_key_shapes(cfg: DeformNetConfig | None = None) -> dict[str, tuple[int, ...]]:
    """Parameter names and shapes of a configuration (the official ones by default)."""
    return {k: tuple(v.shape) for k, v in DeformNet(cfg).state_dict().items()}
