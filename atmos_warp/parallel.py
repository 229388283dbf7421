"""Both cores for the precompute and its adjoint: a worker process computing half of the r rows.

Warp's CPU backend runs a kernel on one core, and launches from two Python threads serialize.
Processes do run in parallel, so every array (and every gradient array) lives in POSIX shared
memory, mapped by the main process and one worker process alike (`wp.array(..., copy=False)`
aliases the mapping). The expensive 4D kernels take an `r_offset`; a split launch gives rows
[0, R/2) to the main process and [R/2, R) to the worker, which writes its texels straight into
the shared output. Forward results are bit-identical to a single-process run (same kernels,
same inputs, disjoint outputs; tested).

Adjoint kernels (Warp's, launched with adjoint=True, and our hand-written ones) also *add* into
arrays that any row may touch (a table texel is read by many texels). Those arguments are
`accumulated`: the worker adds into a zeroed scratch array of its own, which the main process
adds into the real one afterwards, so no two processes write the same memory. The tape stays
in the main process; the launches it records call back into the splitter.
"""

from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np
import warp as wp

_WARP_DTYPES = {"vec2": wp.vec2, "vec3": wp.vec3, "vec4": wp.vec4, "float32": wp.float32, "int32": wp.int32}
_COMPONENTS = {"vec2": 2, "vec3": 3, "vec4": 4, "float32": 1, "int32": 1}
_NUMPY_OF = {"vec2": np.float32, "vec3": np.float32, "vec4": np.float32, "float32": np.float32, "int32": np.int32}


def _dtype_name(dtype) -> str:
    if dtype == wp.float32:
        return "float32"
    if dtype == wp.int32:
        return "int32"
    if getattr(dtype, "_wp_scalar_type_", None) == wp.float32 and getattr(dtype, "_length_", 0) in (2, 3, 4):
        return f"vec{dtype._length_}"
    raise TypeError(f"no shared-memory support for Warp dtype {dtype}")


class SharedArrays:
    """Allocates Warp arrays in shared memory and describes them for the worker."""

    def __init__(self) -> None:
        self._segments: list[shared_memory.SharedMemory] = []
        self._descriptions: dict[int, tuple] = {}
        atexit.register(self.release)

    def array(self, values: np.ndarray | None, shape, dtype) -> wp.array:
        name = _dtype_name(dtype)
        shape = tuple(int(n) for n in np.atleast_1d(shape))
        numpy_shape = shape + ((_COMPONENTS[name],) if _COMPONENTS[name] > 1 else ())
        nbytes = max(int(np.prod(numpy_shape)) * np.dtype(_NUMPY_OF[name]).itemsize, 1)
        segment = shared_memory.SharedMemory(create=True, size=nbytes)
        self._segments.append(segment)
        view = np.ndarray(numpy_shape, dtype=_NUMPY_OF[name], buffer=segment.buf)
        view[...] = 0 if values is None else np.asarray(values).reshape(numpy_shape)
        array = wp.array(view, dtype=dtype, device="cpu", copy=False)
        self._descriptions[id(array)] = ("shared", segment.name, numpy_shape, name)
        # The array keeps its mapping alive: closing a segment unmaps it under the array's feet.
        array._atmos_warp_shared_view = view
        array._atmos_warp_segment = segment
        return array

    def describe(self, value):
        """A picklable stand-in for a kernel argument."""
        if isinstance(value, wp.array):
            try:
                return self._descriptions[id(value)]
            except KeyError:
                raise ValueError("a split launch got an array outside shared memory") from None
        if hasattr(value, "bottom_radius"):  # the Atmosphere struct
            return ("atmosphere", (float(value.bottom_radius), float(value.top_radius), float(value.mu_s_min), float(value.sun_angular_radius)))
        if value is None:  # the adjoint of a non-differentiable argument
            return ("none",)
        if isinstance(value, (bool, int, np.integer)):
            return ("int", int(value))
        return ("float", float(value))

    def release(self) -> None:
        """Unlink the segments' names; each mapping lives on as long as its array does."""
        for segment in self._segments:
            try:
                segment.unlink()
            except FileNotFoundError:
                pass
        self._segments.clear()


class _PipeConnection:
    """Pickled messages over a pair of byte streams (a subprocess's stdin and stdout)."""

    def __init__(self, reader, writer) -> None:
        self._reader, self._writer = reader, writer

    def send(self, message) -> None:
        pickle.dump(message, self._writer, protocol=pickle.HIGHEST_PROTOCOL)
        self._writer.flush()

    def recv(self):
        return pickle.load(self._reader)


def _worker_main(connection) -> None:
    from . import kernel_variants

    kernels = kernel_variants.load("float32")
    attached: dict[str, tuple[shared_memory.SharedMemory, wp.array]] = {}

    def decode(description):
        kind, *rest = description
        if kind == "shared":
            name, numpy_shape, dtype_name = rest
            if name not in attached:
                segment = shared_memory.SharedMemory(name=name)
                # Python < 3.13 registers attached segments too; the main process owns them.
                resource_tracker.unregister(segment._name, "shared_memory")
                view = np.ndarray(numpy_shape, dtype=_NUMPY_OF[dtype_name], buffer=segment.buf)
                attached[name] = (segment, wp.array(view, dtype=_WARP_DTYPES[dtype_name], device="cpu", copy=False))
            return attached[name][1]
        if kind == "atmosphere":
            atmosphere = kernels.geometry.Atmosphere()
            (atmosphere.bottom_radius, atmosphere.top_radius, atmosphere.mu_s_min, atmosphere.sun_angular_radius) = rest[0]
            return atmosphere
        if kind == "int":
            return rest[0]
        if kind == "none":
            return None
        return kernels.precision.real(rest[0])

    while True:
        try:
            message = connection.recv()
        except EOFError:
            break
        if message is None:
            break
        module_name, kernel_name, dim, arguments, adjoint_arguments = message
        try:
            kernel = getattr(getattr(kernels, module_name), kernel_name)
            inputs = [decode(a) for a in arguments]
            if adjoint_arguments is None:
                wp.launch(kernel, dim=dim, inputs=inputs, device="cpu")
            else:
                adj_inputs = [decode(a) for a in adjoint_arguments]
                wp.launch(kernel, dim=dim, inputs=inputs, adj_inputs=adj_inputs, adjoint=True, device="cpu")
            connection.send(None)
        except Exception as error:  # report, do not hang the main process
            connection.send(repr(error))


def _serve_on_standard_streams() -> None:
    """Entry point of the worker subprocess; its stdout carries only the protocol."""
    import signal

    # Ctrl-C reaches the whole process group; the main process handles it and closes us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed (Warp's messages) goes to stderr instead
    _worker_main(_PipeConnection(sys.stdin.buffer, protocol_out))


class RowSplitter:
    """Runs the second half of the r rows of split launches in a worker process."""

    def __init__(self, shared: SharedArrays) -> None:
        # A plain subprocess (not multiprocessing's spawn, which re-runs the caller's script).
        self.shared = shared
        package_parent = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_parent, env.get("PYTHONPATH")]))
        # Its own process group: a Ctrl-C (sent to the terminal's foreground group) reaches only the
        # main process, which stops the worker; otherwise a worker still importing Warp, before it
        # could ignore SIGINT, died with a traceback (seen once the first stage came sooner).
        self._process = subprocess.Popen(
            [sys.executable, "-m", "atmos_warp.parallel"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
            process_group=0,
        )
        self._connection = _PipeConnection(self._process.stdout, self._process.stdin)
        self._scratch: dict[tuple, wp.array] = {}
        self._broken = ""  # the kernel an interruption stopped, if any

    def launch(
        self,
        kernel,
        module_name: str,
        kernel_name: str,
        dim: tuple[int, ...],
        inputs: list,
        accumulated: tuple[int, ...] = (),
        adj_inputs: list | None = None,
        adj_accumulated: tuple[int, ...] = (),
    ) -> None:
        """Launch `kernel` over `dim`, whose first axis (r) is split; r_offset is appended to inputs.

        `accumulated` (indices into inputs) are arrays the kernel adds into from any row. With
        `adj_inputs` this is Warp's adjoint launch of the kernel (adjoint=True), and
        `adj_accumulated` indexes the adjoint arrays it adds into.
        """
        rows = dim[0]
        half = rows // 2
        worker_dim = (rows - half,) + tuple(dim[1:])
        pairs: list[tuple[wp.array, wp.array]] = []
        worker_inputs = self._with_scratch("input", inputs, accumulated, pairs)
        arguments = [self.shared.describe(value) for value in worker_inputs] + [("int", half)]
        adjoint_arguments = None
        if adj_inputs is not None:
            worker_adj = self._with_scratch("adjoint", adj_inputs, adj_accumulated, pairs)
            adjoint_arguments = [self.shared.describe(value) for value in worker_adj] + [("none",)]
        if self._broken:
            raise RuntimeError(f"the worker process was stopped by an earlier interruption ({self._broken}); "
                               "start a new precomputation")
        self._connection.send((module_name, kernel_name, worker_dim, arguments, adjoint_arguments))
        try:
            if half:
                main_dim = (half,) + tuple(dim[1:])
                if adj_inputs is None:
                    wp.launch(kernel, dim=main_dim, inputs=[*inputs, 0], device="cpu", record_tape=False)
                else:
                    wp.launch(
                        kernel, dim=main_dim, inputs=[*inputs, 0], adj_inputs=[*adj_inputs, None], adjoint=True,
                        device="cpu", record_tape=False,
                    )
            error = self._connection.recv()
        except EOFError:
            raise RuntimeError(f"worker process died in {kernel_name} (exit status {self._process.wait()})") from None
        except BaseException:
            # Interrupted (Ctrl-C) with the worker's reply unread: its protocol is out of step and
            # its rows half written. Stop it; later launches refuse instead of mixing results.
            self._broken = kernel_name
            self._process.kill()
            raise
        if error is not None:
            raise RuntimeError(f"worker process failed in {kernel_name}: {error}")
        for original, scratch in pairs:
            original.numpy()[...] += scratch.numpy()  # CPU arrays: numpy() views, no copy

    def _with_scratch(self, role: str, values: list, indices: tuple[int, ...], pairs: list) -> list:
        """`values` with the arrays at `indices` replaced by zeroed scratch arrays (cached by shape)."""
        values = list(values)
        for index in indices:
            original = values[index]
            key = (role, index, tuple(original.shape), original.dtype)
            scratch = self._scratch.get(key)
            if scratch is None:
                scratch = self._scratch[key] = self.shared.array(None, original.shape, original.dtype)
            else:
                scratch.zero_()
            values[index] = scratch
            pairs.append((original, scratch))
        return values

    def close(self) -> None:
        if self._process.poll() is None:
            try:
                self._connection.send(None)
                self._process.wait(timeout=10)
            except (BrokenPipeError, OSError, subprocess.TimeoutExpired):
                self._process.kill()


if __name__ == "__main__":
    _serve_on_standard_streams()
