"""Dense graph layers of the relation encoder: DenseGATConv, DenseGCNConv and DenseSAGEConv
as torch-geometric 2.8.1 defines them (the same parameters under the same names, the same
initialisation draws and the same operations in the same order, so a checkpoint loads
either way and gives the same bits), without importing torch-geometric: its package import
pulls in ``torch._dynamo`` (~1.2 s of every ``orr-nav run --method orr``; the fast-loop issue).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _glorot(t: Tensor) -> None:
    bound = math.sqrt(6.0 / (t.size(-2) + t.size(-1)))
    t.data.uniform_(-bound, bound)


class DenseLinear(nn.Module):
    """``torch_geometric.nn.dense.Linear`` with a known input size: ``F.linear``, weight
    ``(out, in)``; ``"glorot"`` or the default Kaiming-uniform (a = √5) weight, zero or the
    default uniform(±1/√in) bias."""

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True,
                 weight_initializer: str | None = None) -> None:
        super().__init__()
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.weight_initializer = weight_initializer
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        if self.weight_initializer == "glorot":
            _glorot(self.weight)
        else:
            bound = math.sqrt(6 / ((1 + 5.0) * self.in_channels))
            self.weight.data.uniform_(-bound, bound)
        if self.bias is not None:
            bound = 1.0 / math.sqrt(self.in_channels)
            self.bias.data.uniform_(-bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x, self.weight, self.bias)


def _batched(x: Tensor, adj: Tensor) -> tuple[Tensor, Tensor]:
    return (x.unsqueeze(0) if x.dim() == 2 else x), (adj.unsqueeze(0) if adj.dim() == 2 else adj)


class DenseGATConv(nn.Module):
    """Graph attention on a dense adjacency (Veličković et al.; torch-geometric's
    ``DenseGATConv``): heads ``heads`` of ``out_channels``, concatenated or averaged; self
    loops added; padded nodes (``mask`` 0) output zeros."""

    def __init__(self, in_channels: int, out_channels: int, heads: int = 1, concat: bool = True,
                 negative_slope: float = 0.2, dropout: float = 0.0, bias: bool = True) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.heads = in_channels, out_channels, heads
        self.concat, self.negative_slope, self.dropout = concat, negative_slope, dropout
        self.lin = DenseLinear(in_channels, heads * out_channels, bias=False, weight_initializer="glorot")
        self.att_src = nn.Parameter(torch.empty(1, 1, heads, out_channels))
        self.att_dst = nn.Parameter(torch.empty(1, 1, heads, out_channels))
        size = heads * out_channels if concat else out_channels
        self.bias = nn.Parameter(torch.empty(size)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.lin.reset_parameters()
        _glorot(self.att_src)
        _glorot(self.att_dst)
        if self.bias is not None:
            self.bias.data.fill_(0.0)

    def forward(self, x: Tensor, adj: Tensor, mask: Tensor | None = None, add_loop: bool = True) -> Tensor:
        x, adj = _batched(x, adj)
        H, C = self.heads, self.out_channels
        B, N, _ = x.size()
        if add_loop:
            adj = adj.clone()
            idx = torch.arange(N, dtype=torch.long, device=adj.device)
            adj[:, idx, idx] = 1.0
        x = self.lin(x).view(B, N, H, C)
        alpha_src = torch.sum(x * self.att_src, dim=-1)
        alpha_dst = torch.sum(x * self.att_dst, dim=-1)
        alpha = alpha_src.unsqueeze(1) + alpha_dst.unsqueeze(2)  # [B, N, N, H]
        alpha = F.leaky_relu(alpha, self.negative_slope)
        alpha = alpha.masked_fill(adj.unsqueeze(-1) == 0, float("-inf"))
        alpha = alpha.softmax(dim=2)
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)
        out = torch.matmul(alpha.movedim(3, 1), x.movedim(2, 1)).movedim(1, 2)  # [B, N, H, C]
        out = out.reshape(B, N, H * C) if self.concat else out.mean(dim=2)
        if self.bias is not None:
            out = out + self.bias
        if mask is not None:
            out = out * mask.view(-1, N, 1).to(x.dtype)
        return out


class DenseGCNConv(nn.Module):
    """Graph convolution on a dense adjacency (Kipf & Welling; torch-geometric's
    ``DenseGCNConv``): symmetric normalisation with self loops, A's values as edge weights."""

    def __init__(self, in_channels: int, out_channels: int, improved: bool = False,
                 bias: bool = True) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.improved = in_channels, out_channels, improved
        self.lin = DenseLinear(in_channels, out_channels, bias=False, weight_initializer="glorot")
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.lin.reset_parameters()
        if self.bias is not None:
            self.bias.data.fill_(0.0)

    def forward(self, x: Tensor, adj: Tensor, mask: Tensor | None = None, add_loop: bool = True) -> Tensor:
        x, adj = _batched(x, adj)
        B, N, _ = adj.size()
        if add_loop:
            adj = adj.clone()
            idx = torch.arange(N, dtype=torch.long, device=adj.device)
            adj[:, idx, idx] = 1 if not self.improved else 2
        out = self.lin(x)
        deg_inv_sqrt = adj.sum(dim=-1).clamp(min=1).pow(-0.5)
        adj = deg_inv_sqrt.unsqueeze(-1) * adj * deg_inv_sqrt.unsqueeze(-2)
        out = torch.matmul(adj, out)
        if self.bias is not None:
            out = out + self.bias
        if mask is not None:
            out = out * mask.view(B, N, 1).to(x.dtype)
        return out


class DenseSAGEConv(nn.Module):
    """GraphSAGE with mean aggregation on a dense adjacency (Hamilton et al.; torch-geometric's
    ``DenseSAGEConv``): ``W_rel · mean_j(A_ij x_j) + W_root · x_i``."""

    def __init__(self, in_channels: int, out_channels: int, normalize: bool = False,
                 bias: bool = True) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.normalize = in_channels, out_channels, normalize
        self.lin_rel = DenseLinear(in_channels, out_channels, bias=False)
        self.lin_root = DenseLinear(in_channels, out_channels, bias=bias)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.lin_rel.reset_parameters()
        self.lin_root.reset_parameters()

    def forward(self, x: Tensor, adj: Tensor, mask: Tensor | None = None) -> Tensor:
        x, adj = _batched(x, adj)
        B, N, _ = adj.size()
        out = torch.matmul(adj, x)
        out = out / adj.sum(dim=-1, keepdim=True).clamp(min=1)
        out = self.lin_rel(out) + self.lin_root(x)
        if self.normalize:
            out = F.normalize(out, p=2.0, dim=-1)
        if mask is not None:
            out = out * mask.view(B, N, 1).to(x.dtype)
        return out


__all__ = ["DenseGATConv", "DenseGCNConv", "DenseLinear", "DenseSAGEConv"]
