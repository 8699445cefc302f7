"""
Mixed precision for the encoders, and the fast optimizer settings, of the project's algorithms.

Only the observation encoders (``GridCNN``, MLP extractors) run under ``torch.autocast``: they hold most of the
multiply-adds. Everything whose numerics matter stays float32: the heat kernel (a series of matrix powers), the
attention softmax, the losses, the policy's distribution, the target-critic update and the optimizer state. The
encoder's output is cast back to float32 before anything else sees it. Weights are always stored in float32, so a
model trained in bfloat16 loads and runs in float32 and back: precision is a run-time setting, not part of a model.

Measured on this project's 2-core CPU with AMX (torch 2.13): GridCNN forward + backward on 1,024 observations,
one thread, 205 ms in float32 and 50-67 ms under bfloat16 autocast (benchmarks/bench_train.py has the end-to-end
figures). Without native bfloat16 (no AMX, no AVX-512 BF16) autocast emulates it and is slower than float32, so
``"auto"`` keeps float32 there (measured on a CPU with AVX2 only: 2,630 ms against 251 ms;
benchmarks/results/bench_train_no_native_bf16.md).
"""

import functools
import inspect
import os
from contextlib import nullcontext
from typing import Any, ContextManager, Optional, Union

import torch as th

#: The values of the ``precision`` argument.
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


@functools.lru_cache(maxsize=1)
def _cpuinfo_lines() -> tuple[str, ...]:
    """The lines of ``/proc/cpuinfo`` (Linux), none where it cannot be read."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return tuple(cpuinfo)
    except OSError:
        return ()


def cpu_bf16_support() -> str:
    """
    How this CPU computes bfloat16, read from ``/proc/cpuinfo`` on Linux: ``"amx"`` (Intel AMX), ``"avx512_bf16"``
    (AVX-512 BF16 without AMX) or ``"none"`` (emulated; also where that cannot be told).
    """
    flags = {flag for line in _cpuinfo_lines() if line.startswith("flags") for flag in line.split(":", 1)[1].split()}
    return "amx" if "amx_bf16" in flags else "avx512_bf16" if "avx512_bf16" in flags else "none"


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (Intel AMX or AVX-512 BF16); ``False`` where that cannot be told."""
    return cpu_bf16_support() != "none"


def cpu_model_name() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` on Linux (``"unknown"`` where it cannot be read)."""
    return next((line.split(":", 1)[1].strip() for line in _cpuinfo_lines() if line.startswith("model name")), "unknown")


def auto_cpu_precision() -> str:
    """What ``precision="auto"`` trains the encoders in on this CPU: ``"bf16"`` or ``"fp32"``."""
    return precision_name(resolve_precision("auto", "cpu"))


def machine_summary(cuda: bool = True) -> dict[str, Any]:
    """
    What a run's numbers depend on here, for its records: the CPU, whether it has native bfloat16 (which decides
    what ``precision="auto"`` does on it), the cores and the torch build.

    :param cuda: name the GPU, if there is one (this initialises CUDA in the process: pass ``False`` where the
        process trains on the CPU).
    """
    return dict(cpu=cpu_model_name(), cpu_count=os.cpu_count(), native_bf16=cpu_has_native_bf16(),
                auto_precision_cpu=auto_cpu_precision(), torch=str(th.__version__),
                cuda=th.cuda.get_device_name(0) if cuda and th.cuda.is_available() else None)


def resolve_precision(precision: str, device: Union[th.device, str]) -> Optional[th.dtype]:
    """
    The autocast dtype of the encoders for a ``precision`` setting on ``device``.

    :param precision: ``"auto"``: bfloat16 on a CPU with native bfloat16 and on CUDA (float16 on a GPU without
        bfloat16), float32 elsewhere; ``"fp32"``: no autocast; ``"bf16"``: bfloat16 (on a CPU without native
        support it is emulated: correct but slow); ``"fp16"``: float16, CUDA only (with a gradient scaler).
    :param device: the device the model runs on.
    :return: ``None`` for float32, else ``th.bfloat16`` or ``th.float16``.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
    device_type = th.device(device).type
    if precision == "fp32":
        return None
    if device_type not in ("cpu", "cuda"):
        if precision == "auto":
            return None
        raise ValueError(f"precision={precision!r} is supported on CPU and CUDA, not on {device_type!r}; use 'fp32'.")
    if precision == "fp16":
        if device_type != "cuda":
            raise ValueError("precision='fp16' needs a CUDA device (CPU autocast is bfloat16); use 'bf16' or 'auto'.")
        return th.float16
    if precision == "bf16":
        if device_type == "cuda" and not th.cuda.is_bf16_supported():
            raise ValueError("This GPU has no bfloat16; use precision='fp16' (with a gradient scaler) or 'auto'.")
        return th.bfloat16
    # auto
    if device_type == "cuda":
        return th.bfloat16 if th.cuda.is_bf16_supported() else th.float16
    return th.bfloat16 if cpu_has_native_bf16() else None


def precision_name(dtype: Optional[th.dtype]) -> str:
    """``"fp32"``, ``"bf16"`` or ``"fp16"`` for an autocast dtype (``None`` is float32)."""
    return {None: "fp32", th.bfloat16: "bf16", th.float16: "fp16"}[dtype]


def autocast(device: Union[th.device, str], dtype: Optional[th.dtype]) -> ContextManager:
    """
    ``torch.autocast`` for ``dtype`` on ``device``, or a context that does nothing for float32.

    :param device: the tensors' device.
    :param dtype: ``None`` (float32), ``th.bfloat16`` or ``th.float16``.
    """
    if dtype is None:
        return nullcontext()
    return th.autocast(device_type=th.device(device).type, dtype=dtype)


def _autocast_dtype(device_type: str) -> Optional[th.dtype]:
    """The dtype of the autocast region open on ``device_type``, ``None`` when none is."""
    try:
        if not th.is_autocast_enabled(device_type):
            return None
        return th.get_autocast_dtype(device_type)
    except TypeError:  # torch < 2.4 has per-device functions only
        if device_type == "cpu":
            return th.get_autocast_cpu_dtype() if th.is_autocast_cpu_enabled() else None
        return th.get_autocast_gpu_dtype() if th.is_autocast_enabled() else None


def autocast_active(device: Union[th.device, str], dtype: th.dtype) -> bool:
    """Whether the code runs inside an autocast region of ``dtype`` on ``device``'s type already."""
    return _autocast_dtype(th.device(device).type) == dtype


def float32_region(device: Union[th.device, str]) -> ContextManager:
    """
    A region where autocast is off (everything after the encoders), or a context that does nothing when no autocast
    is on. Needed inside a rollout's autocast region (``CoolmanActorCriticPolicy.rollout_autocast``).

    :param device: the tensors' device.
    """
    device_type = th.device(device).type
    if _autocast_dtype(device_type) is None:
        return nullcontext()
    return th.autocast(device_type=device_type, enabled=False)


def encode(extractor: th.nn.Module, observations: th.Tensor, dtype: Optional[th.dtype]) -> Any:
    """
    Run an encoder under autocast and return float32 features (what the heat critic, the heads and the losses get).
    Inside an open region of the same dtype (a rollout's) it runs there, with the region's cached
    weight copies.

    Shapes:
        - observations: (batch, *obs_shape), preprocessed
        - output: (batch, features_dim) float32 (or a tuple of such, for SB3's separate actor/critic extraction)

    :param extractor: the features extractor.
    :param observations: its input.
    :param dtype: the autocast dtype (``None``: float32, no autocast).
    """
    if dtype is None:
        return extractor(observations)
    if autocast_active(observations.device, dtype):
        return extractor(observations).float()
    with autocast(observations.device, dtype):
        features = extractor(observations)
    return features.float()


@functools.lru_cache(maxsize=8)
def _fused_adam_works(device_type: str) -> bool:
    if "fused" not in inspect.signature(th.optim.Adam).parameters:
        return False
    try:
        parameter = th.nn.Parameter(th.zeros(1, device=device_type))
        optimizer = th.optim.Adam([parameter], fused=True)
        parameter.grad = th.ones_like(parameter)
        optimizer.step()
    except (RuntimeError, TypeError, ValueError):
        return False
    return True


def fast_adam_kwargs(device: Union[th.device, str] = "cpu") -> dict[str, Any]:
    """
    Optimizer keyword arguments for the fastest Adam step torch offers on ``device``: ``fused=True`` where torch
    has a fused Adam kernel for it (CUDA; CPU since torch 2.4), else ``foreach=True`` (one multi-tensor kernel
    instead of a loop over the parameters, which cost 10% of a CoolmanPPO update in the profile).

    :param device: the parameters' device.
    :return: ``{"fused": True}`` or ``{"foreach": True}``.
    """
    device_type = th.device(device).type
    return {"fused": True} if _fused_adam_works(device_type) else {"foreach": True}


def with_fast_adam(optimizer_class: Any, optimizer_kwargs: Optional[dict[str, Any]], device: Union[th.device, str]):
    """
    ``optimizer_kwargs`` with :func:`fast_adam_kwargs` added when the optimizer is Adam (or AdamW) and the user chose
    neither ``fused`` nor ``foreach``; any other optimizer, or an explicit choice, is left as it is.

    :param optimizer_class: the optimizer class (``None``: Adam, SB3's default).
    :param optimizer_kwargs: the user's optimizer keyword arguments.
    :param device: the parameters' device.
    :return: the keyword arguments to use.
    """
    kwargs = dict(optimizer_kwargs or {})
    if optimizer_class not in (None, th.optim.Adam, th.optim.AdamW) or "fused" in kwargs or "foreach" in kwargs:
        return kwargs
    return {**kwargs, **fast_adam_kwargs(device)}
