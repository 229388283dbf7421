"""Every core for the precompute and its adjoint: the r rows split over N processes.

Warp's CPU backend runs a kernel on one core, and launches from two Python threads serialize.
Processes do run in parallel, so every array (and every gradient array) lives in POSIX shared
memory, mapped by the main process and the N - 1 worker processes alike (`wp.array(...,
copy=False)` aliases the mapping). The expensive 4D kernels take an `r_offset`; a split launch
gives each process an even share of the R rows (`row_bounds`: R // N or R // N + 1 rows,
the first share to the main process), and every process writes its texels straight into the
shared output. Forward results are bit-identical to a single-process run (same kernels, same
inputs, disjoint outputs; tested).

Adjoint kernels (Warp's, launched with adjoint=True, and our hand-written ones) also *add* into
arrays that any row may touch (a table texel is read by many texels). Those arguments are
`accumulated`: each worker adds into a zeroed scratch array of its own, so no two processes
write the same memory, and the scratch arrays are then summed into the real one. The sum is
split too: the N processes each add up (and zero again, for the next launch) one N-th of the
elements of every scratch array, so its wall time stays that of adding N - 1 arrays of 1/N the
size, about one array's worth, whatever N (small arrays, where the messages would cost more,
are summed by the main process). Every element is summed in the same order (the real array,
then worker 1, 2, ...), whatever the split. The tape stays in the main process; the launches it
records call back into the splitter.

A worker that dies (killed, out of memory) closes its pipe: the next message to it or from it
raises `WorkerProcessDied`, the other workers are stopped and the splitter refuses further
launches; the caller unlinks the shared memory as for any other error.
"""

from __future__ import annotations

import atexit
import itertools
import os
import pickle
import signal
import subprocess
import sys
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np
import warp as wp

from .errors import WorkerProcessDied
from .interrupts import ignore_stopping_signals, raise_if_stopped, stopping_signals_blocked

_WARP_DTYPES = {"vec2": wp.vec2, "vec3": wp.vec3, "vec4": wp.vec4, "float32": wp.float32, "int32": wp.int32}
_COMPONENTS = {"vec2": 2, "vec3": 3, "vec4": 4, "float32": 1, "int32": 1}
_NUMPY_OF = {"vec2": np.float32, "vec3": np.float32, "vec4": np.float32, "float32": np.float32, "int32": np.int32}

#: Segment names start with this and the owner's process id (/dev/shm/atmos_warp_<pid>_<n>), so
#: that a leftover segment names the process that left it (tests/test_interrupt.py looks for them).
SEGMENT_PREFIX = "atmos_warp_"
_segment_numbers = itertools.count()


def segment_name_prefix(pid: int | None = None) -> str:
    """The start of the names of the shared-memory segments process `pid` (default: this one) creates."""
    return f"{SEGMENT_PREFIX}{os.getpid() if pid is None else pid}_"


def _dtype_name(dtype) -> str:
    if dtype == wp.float32:
        return "float32"
    if dtype == wp.int32:
        return "int32"
    if getattr(dtype, "_wp_scalar_type_", None) == wp.float32 and getattr(dtype, "_length_", 0) in (2, 3, 4):
        return f"vec{dtype._length_}"
    raise TypeError(f"no shared-memory support for Warp dtype {dtype}")


def _start_resource_tracker_deaf_to_hangups() -> None:
    """Start multiprocessing's resource tracker (if not running) so that SIGHUP does not kill it.

    The tracker is a process of our process group that unlinks the segments of a process killed
    outright (SIGKILL). It ignores SIGINT and SIGTERM but not SIGHUP, which a closed terminal sends
    to the whole group: it would die, and our own unlinking would then make its relaunched successor
    print a traceback about names it never saw. Started with the signal blocked, it keeps it blocked.
    """
    with stopping_signals_blocked():
        resource_tracker.ensure_running()


class SharedArrays:
    """Allocates Warp arrays in shared memory and describes them for the worker."""

    def __init__(self) -> None:
        _start_resource_tracker_deaf_to_hangups()
        self._segments: list[shared_memory.SharedMemory] = []
        self._descriptions: dict[int, tuple] = {}
        atexit.register(self.release)

    def array(self, values: np.ndarray | None, shape, dtype) -> wp.array:
        name = _dtype_name(dtype)
        shape = tuple(int(n) for n in np.atleast_1d(shape))
        numpy_shape = shape + ((_COMPONENTS[name],) if _COMPONENTS[name] > 1 else ())
        nbytes = max(int(np.prod(numpy_shape)) * np.dtype(_NUMPY_OF[name]).itemsize, 1)
        # A stopping signal between the creation and the bookkeeping would leave the segment behind.
        with stopping_signals_blocked():
            segment_name = f"{segment_name_prefix()}{next(_segment_numbers)}"
            segment = shared_memory.SharedMemory(create=True, size=nbytes, name=segment_name)
            self._segments.append(segment)
        view = np.ndarray(numpy_shape, dtype=_NUMPY_OF[name], buffer=segment.buf)
        if values is not None:  # a new segment reads as zeros (ftruncate): writing them would only map every page here
            view[...] = np.asarray(values).reshape(numpy_shape)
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
        with stopping_signals_blocked():  # all of them, even if a signal arrives meanwhile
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
        try:
            if message[0] == "sum":  # one part of the sum of the scratch arrays (RowSplitter._sum_scratch)
                _, pairs, part, parts = message
                for original, scratches in pairs:
                    _add_and_zero_part(decode(original).numpy(), [decode(scratch).numpy() for scratch in scratches], part, parts)
            else:
                _, module_name, kernel_name, dim, arguments, adjoint_arguments = message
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
    # Ctrl-C, kill and a closed terminal reach the whole process group; the main process handles
    # them and stops us (or, killed outright, closes our stdin, and we end at its EOF).
    ignore_stopping_signals()
    protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed (Warp's messages) goes to stderr instead
    _worker_main(_PipeConnection(sys.stdin.buffer, protocol_out))


def row_bounds(rows: int, processes: int) -> list[int]:
    """Process i computes rows [bounds[i], bounds[i + 1]): shares of R // N or R // N + 1 rows."""
    return [rows * i // processes for i in range(processes + 1)]


#: Below this many elements in all, the main process sums the scratch arrays alone.
_SPLIT_SUM_MIN_ELEMENTS = 1 << 16


def _add_and_zero_part(original: np.ndarray, scratches: list[np.ndarray], part: int, parts: int) -> None:
    """original += every scratch array, on elements [part / parts, (part + 1) / parts) of them; zero those of the scratch."""
    flat = original.reshape(-1)
    low, high = flat.size * part // parts, flat.size * (part + 1) // parts
    for scratch in scratches:
        scratch_flat = scratch.reshape(-1)
        flat[low:high] += scratch_flat[low:high]
        scratch_flat[low:high] = 0


def _how_it_ended(status: int | None) -> str:
    if status is None:
        return "ended"
    if status < 0:
        try:
            return f"was killed by {signal.Signals(-status).name}"
        except ValueError:
            return f"was killed by signal {-status}"
    return f"exited with status {status}"


class _Worker:
    """One worker process (`python -m atmos_warp.parallel`), its pipe and its scratch arrays."""

    def __init__(self, env: dict) -> None:
        # A plain subprocess (not multiprocessing's spawn, which re-runs the caller's script).
        # Started with the stopping signals blocked, so that one reaching the process group while it
        # starts cannot kill it before it ignores them (they wait in ours, and arrive just after).
        with stopping_signals_blocked():
            self.process = subprocess.Popen(
                [sys.executable, "-m", "atmos_warp.parallel"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env
            )
        self.connection = _PipeConnection(self.process.stdout, self.process.stdin)
        self.scratch: dict[tuple, wp.array] = {}

    def died(self, kernel_name: str) -> WorkerProcessDied:
        try:
            status = self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            status = None
        return WorkerProcessDied(
            f"worker process {self.process.pid} {_how_it_ended(status)} during {kernel_name}; the precompute was stopped"
        )

    def send(self, message, kernel_name: str) -> None:
        try:
            self.connection.send(message)
        except (BrokenPipeError, OSError):
            raise self.died(kernel_name) from None

    def receive(self, kernel_name: str):
        try:
            return self.connection.recv()
        except (EOFError, OSError, pickle.UnpicklingError):
            raise self.died(kernel_name) from None

    def stop(self, kill: bool) -> None:
        """Ask the worker to end (killed instead when its replies are out of step) and close its pipe."""
        if self.process.poll() is None and not kill:
            try:
                self.connection.send(None)
                self.process.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()
            except OSError:
                pass


class RowSplitter:
    """Runs split launches over this process and `processes - 1` worker processes (module text)."""

    def __init__(self, shared: SharedArrays, processes: int = 2) -> None:
        self.shared = shared
        self.processes = int(processes)
        package_parent = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_parent, env.get("PYTHONPATH")]))
        self._workers: list[_Worker] = []
        try:
            for _ in range(self.processes - 1):
                self._workers.append(_Worker(env))
        except BaseException:
            self.close()
            raise
        self._broken = ""  # the kernel an interruption or a dead worker stopped, if any

    @property
    def worker_processes(self) -> list[subprocess.Popen]:
        return [worker.process for worker in self._workers]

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
        raise_if_stopped()  # a stopping signal swallowed (atmos_warp.interrupts): stop here
        if self._broken:
            raise RuntimeError(f"the worker processes were stopped by an earlier interruption ({self._broken}); "
                               "start a new precomputation")
        bounds = row_bounds(dim[0], self.processes)
        # (original array, the scratch arrays of the workers that add into it), in worker order
        sums: dict[tuple, tuple[wp.array, list[wp.array]]] = {}
        busy: list[_Worker] = []
        try:
            for worker, low, high in zip(self._workers, bounds[1:-1], bounds[2:]):
                if high == low:
                    continue
                worker_dim = (high - low,) + tuple(dim[1:])
                worker_inputs = self._with_scratch(worker, "input", inputs, accumulated, sums)
                arguments = [self.shared.describe(value) for value in worker_inputs] + [("int", low)]
                adjoint_arguments = None
                if adj_inputs is not None:
                    worker_adj = self._with_scratch(worker, "adjoint", adj_inputs, adj_accumulated, sums)
                    adjoint_arguments = [self.shared.describe(value) for value in worker_adj] + [("none",)]
                worker.send(("launch", module_name, kernel_name, worker_dim, arguments, adjoint_arguments), kernel_name)
                busy.append(worker)
            if bounds[1]:
                main_dim = (bounds[1],) + tuple(dim[1:])
                if adj_inputs is None:
                    wp.launch(kernel, dim=main_dim, inputs=[*inputs, 0], device="cpu", record_tape=False)
                else:
                    wp.launch(
                        kernel, dim=main_dim, inputs=[*inputs, 0], adj_inputs=[*adj_inputs, None], adjoint=True,
                        device="cpu", record_tape=False,
                    )
            errors = [worker.receive(kernel_name) for worker in busy]
            failed = next((error for error in errors if error is not None), None)
            if failed is not None:
                raise RuntimeError(f"worker process failed in {kernel_name}: {failed}")
            if sums:
                self._sum_scratch(list(sums.values()), kernel_name)
        except BaseException:
            # Interrupted (Ctrl-C), a worker dead or failed: replies are unread, rows half written,
            # scratch arrays not summed. Stop the workers; later launches refuse instead of mixing results.
            self._broken = kernel_name
            self.close(kill=True)
            raise

    def _with_scratch(self, worker: _Worker, role: str, values: list, indices: tuple[int, ...], sums: dict) -> list:
        """`values` with the arrays at `indices` replaced by the worker's scratch arrays (zero; cached by shape)."""
        values = list(values)
        for index in indices:
            original = values[index]
            key = (role, index, tuple(original.shape), original.dtype)
            scratch = worker.scratch.get(key)
            if scratch is None:  # made zeroed; the sum zeroes it again after each use
                scratch = worker.scratch[key] = self.shared.array(None, original.shape, original.dtype)
            values[index] = scratch
            sums.setdefault((role, index), (original, []))[1].append(scratch)
        return values

    def _sum_scratch(self, sums: list[tuple[wp.array, list[wp.array]]], kernel_name: str) -> None:
        """original += its scratch arrays, for every pair, and the scratch arrays zeroed (split over the processes)."""
        elements = sum(original.size * len(scratches) for original, scratches in sums)
        parts = self.processes if elements >= _SPLIT_SUM_MIN_ELEMENTS else 1
        if parts > 1:
            described = [
                (self.shared.describe(original), [self.shared.describe(scratch) for scratch in scratches])
                for original, scratches in sums
            ]
            for part, worker in enumerate(self._workers, start=1):
                worker.send(("sum", described, part, parts), kernel_name)
        for original, scratches in sums:  # CPU arrays: numpy() views, no copy
            _add_and_zero_part(original.numpy(), [scratch.numpy() for scratch in scratches], 0, parts)
        if parts > 1:
            errors = [worker.receive(kernel_name) for worker in self._workers]
            failed = next((error for error in errors if error is not None), None)
            if failed is not None:
                raise RuntimeError(f"worker process failed summing the adjoints of {kernel_name}: {failed}")

    def close(self, kill: bool = False) -> None:
        """Stop the workers: asked to end (kill: killed at once, as after an interruption)."""
        for worker in self._workers:
            worker.stop(kill or bool(self._broken))


if __name__ == "__main__":
    _serve_on_standard_streams()
