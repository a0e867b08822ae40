"""The training loss, fused with the output layer that it scores: FaceXHuBERT's Huber loss (δ = 1,
nn.HuberLoss's mean) of each sample's predicted vertices hWᵀ + b + template against its scan.

The output layer is 256 → 3V wide (70,110 on BIWI), so its outputs (B, T, 3V) are training's
largest tensors; with a small encoder the passes over them are most of a step, and a fresh one
costs more than its pass (the kernel zero-fills each page on first touch). Autograd through
nn.Linear, the template's addition and nn.HuberLoss writes five of them a step, four fresh;
``output_losses`` writes two, into buffers kept from step to step (``release_buffers`` frees
them), reading them fewer times:

- forward: the residual r = hWᵀ + (b + template − target), the product added in place to what
  it must cancel, zero in the frames past each sample's covered ones (whatever they hold); the
  clamped residual c = clamp(r, −δ, δ), which is the elementwise loss's derivative; each frame's
  loss Σ c·(r − c/2) (= Σ Huber(r): r²/2 inside δ, δ(|r| − δ/2) outside) as two dot products;
- backward: c scaled in place by each sample's weight (the incoming gradient over its element
  count) is the output's gradient, fed to the layer's two matrix products and the bias's sum.
  It runs once: no second backward through the same graph, no second-order gradients.

Under autocast (or for a layer in half precision) the matrix products run in that precision (its
(B, T, 3V) product and the gradient's cast to it are two more tensors, half the size, made each
step), the residual, the loss and the bias's gradient in float32."""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable

HUBER_DELTA = 1.0  # nn.HuberLoss's default, FaceXHuBERT's loss


def output_losses(hidden: torch.Tensor, layer: nn.Linear, template: torch.Tensor, target: torch.Tensor,
                  covered_frames: list[int]) -> torch.Tensor:
    """(B,) float32: sample b's Huber loss, the mean over the 3V·``covered_frames[b]`` elements of
    its first covered frames (nn.HuberLoss on that sample alone, to float rounding); frames past
    them, padding included, neither count nor get a gradient, whatever the target holds there.

    hidden (B, T, H): the decoder's states; ``layer``: the output layer H → 3V; template (B, V, 3)
    and target (B, T, V, 3), normalised units; for a weights or parameters model the layer H → C,
    template (B, C) zeros and target (B, T, C), the motion (the loss is then in the channels' space).
    Differentiable once in ``hidden`` and the layer's weight and bias (not in the template or target)."""
    b, t = hidden.shape[:2]
    if b == 0 or len(covered_frames) != b or not all(type(n) is int and 0 < n <= t for n in covered_frames):
        raise ValueError(f"covered frames {covered_frames} do not fit a batch of {b} samples of {t} frames: "
                         "one whole number from 1 to the frames per sample")
    if template.shape[0] != b or template[0].numel() != layer.out_features \
            or tuple(target.shape) != (b, t, *template.shape[1:]):
        raise ValueError(f"template {tuple(template.shape)} and target {tuple(target.shape)} do not fit "
                         f"{b} samples of {t} frames of the layer's {layer.out_features} outputs: "
                         "expected (B, V, 3) and (B, T, V, 3), or (B, C) and (B, T, C)")
    counts = torch.tensor(covered_frames, device=hidden.device)
    inside = torch.arange(t, device=hidden.device)[None] < counts[:, None]
    # each frame's share of its sample's mean: 1 / (frames · 3V) where covered, else 0
    frame_weight = inside.to(torch.promote_types(hidden.dtype, torch.float32)) / (counts[:, None] * layer.out_features)
    return _OutputHuber.apply(hidden, layer.weight, layer.bias, template.reshape(b, -1), target.reshape(b, t, -1),
                              frame_weight, tuple(covered_frames))


def release_buffers() -> None:
    """Free the buffers ``output_losses`` keeps between steps (up to twice its largest batch's
    (B, T, 3V) float32 outputs; lent ones are freed when their step's backward has run)."""
    _WORKSPACE.free.clear()


class _Workspace:
    """Float buffers for the (B, T, 3V) residual and clamped residual, kept between steps: on the
    CPU a fresh tensor this size is mapped afresh and zero-filled by the kernel page by page on
    first touch, which costs more than the pass that fills it. At most ``KEPT`` are kept, each as
    large as the largest batch; one is lent to one step at a time (the clamped residual from its
    forward to its backward), so no two steps share one."""

    KEPT = 2

    def __init__(self) -> None:
        self.free: list[torch.Tensor] = []

    def take(self, numel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """A flat buffer of at least ``numel`` elements (its contents: anything)."""
        for i, buf in enumerate(self.free):
            if buf.dtype == dtype and buf.device == device and buf.numel() >= numel:
                return self.free.pop(i)
        return torch.empty(numel, dtype=dtype, device=device)

    def give(self, buf: torch.Tensor) -> None:
        self.free = sorted([*self.free, buf], key=torch.Tensor.numel, reverse=True)[: self.KEPT]


_WORKSPACE = _Workspace()


class _OutputHuber(torch.autograd.Function):
    """The fused layer and loss (module docstring); shapes as ``output_losses`` flattens them:
    hidden (B, T, H), weight (O, H), bias (O,) or None, template (B, O), target (B, T, O),
    frame_weight (B, T) float32, covered (B,) ints."""

    @staticmethod
    def forward(ctx, hidden, weight, bias, template, target, frame_weight, covered):
        b, t, h = hidden.shape
        device = hidden.device.type
        # the products' precision: autocast's (the float32 master weight cast once a step, and the
        # cast kept for the backward), else the layer's; the loss's: float32 (or 64)
        low = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else weight.dtype
        rows, product_weight = hidden.reshape(b * t, h).to(low), weight.to(low)
        dtype = torch.promote_types(weight.dtype, torch.float32)
        numel = b * t * weight.shape[0]
        residual_buf, clamped_buf = (_WORKSPACE.take(numel, dtype, hidden.device) for _ in range(2))
        residual = residual_buf[:numel].view(b, t, -1)
        with torch.autocast(device, enabled=False):
            # what the product must cancel, b + template − target (one pass over the target; the small
            # displacement exact where the template is near the scan), then the product added to it
            offset = template[:, None] if bias is None else template[:, None] + bias
            torch.sub(offset, target, out=residual)
            flat = residual.view(b * t, -1)
            if low == dtype:
                flat.addmm_(rows, product_weight.t())
            else:  # the product in low precision, added in float32
                flat.add_(rows @ product_weight.t())
            for s, n in enumerate(covered):
                residual[s, n:] = 0  # past the covered frames: nothing counts, whatever they hold
            clamped = torch.clamp(residual, -HUBER_DELTA, HUBER_DELTA, out=clamped_buf[:numel].view(b, t, -1))
            # rows as (1, O) matrices, each dotted with the transpose of another: a (1, O) × (O, 1)
            # product per frame (the transposed view's strides let the BLAS read it as it lies)
            flat_c, flat_r = clamped.view(b * t, 1, -1), residual.view(b * t, 1, -1)
            per_frame = torch.bmm(flat_c, flat_r.transpose(1, 2)) - 0.5 * torch.bmm(flat_c, flat_c.transpose(1, 2))
        _WORKSPACE.give(residual_buf)
        if any(ctx.needs_input_grad):
            ctx.save_for_backward(rows, product_weight, frame_weight)
            ctx.clamped, ctx.clamped_buf, ctx.hidden_shape = clamped, clamped_buf, hidden.shape
        else:  # no backward will come (validation)
            _WORKSPACE.give(clamped_buf)
        return (per_frame.view(b, t) * frame_weight).sum(1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_losses):
        if ctx.clamped is None:
            raise RuntimeError("output_losses runs one backward: its buffer was scaled in place by the first and "
                               "lent to the next step (compute the loss again for another backward)")
        rows, product_weight, frame_weight = ctx.saved_tensors
        grad = ctx.clamped.mul_((grad_losses[:, None] * frame_weight)[..., None]).view(rows.shape[0], -1)
        low = grad.to(rows.dtype)  # the products' precision (autograd casts each result to its input's)
        with torch.autocast(rows.device.type, enabled=False):
            grad_hidden = (low @ product_weight).view(ctx.hidden_shape) if ctx.needs_input_grad[0] else None
            grad_weight = low.t() @ rows if ctx.needs_input_grad[1] else None
            grad_bias = grad.sum(0) if ctx.needs_input_grad[2] else None
        _WORKSPACE.give(ctx.clamped_buf)
        ctx.clamped = ctx.clamped_buf = None
        return grad_hidden, grad_weight, grad_bias, None, None, None, None
