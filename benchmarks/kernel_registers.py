"""Registers per thread of every warpdem CUDA kernel, and the occupancy they allow, without a GPU.

Warp compiles the kernel modules ahead of time for a CUDA architecture (``wp.compile_aot_module``
runs NVRTC, which needs no driver), and the cubin's per-function attributes give each kernel's
registers per thread and stack frame (local memory: spills and arrays the compiler could not
keep in registers). From the registers follows how many threads an SM holds at Warp's block
size of 256: a kernel of more than 128 registers runs one block, 8 of an H100's 64 warps, and a
thread-per-pair loop of dependent loads then has almost nothing to hide their latency behind.

    python benchmarks/kernel_registers.py                     # sm_90 (H100, H200)
    python benchmarks/kernel_registers.py --cap pair_contacts=128 --cap sum_forces=128

``--cap KERNEL=N`` compiles KERNEL with ``cuda_max_registers=N``, to see what a cap costs in
stack (spills) before measuring its speed on a card. Needs pyelftools (``pip install
".[bench]"``).
"""
from __future__ import annotations

import argparse
import importlib
import json
import tempfile
from pathlib import Path
from typing import Any

import warp as wp

try:
    from elftools.elf.elffile import ELFFile
except ImportError:
    raise SystemExit("kernel_registers.py reads cubins with pyelftools: pip install -e '.[bench]'") from None

MODULES = ("bodies", "forces", "integrate", "neighbours", "platen", "voxels")

# .nv.info records of a cubin: (format, attribute, payload); EIFMT_SVAL records carry a size
# and, for these two attributes, (function symbol index, value)
EIFMT_SVAL = 0x04
EIATTR_FRAME_SIZE = 0x11  # bytes of local memory a thread's stack frame takes
EIATTR_REGCOUNT = 0x2F

# sm_80 and sm_90 (A100, H100, H200): registers and limits of one SM
REGISTERS_PER_SM = 65536
REGISTER_UNIT_PER_WARP = 256  # a warp's registers are allocated in units of 256
MAX_WARPS_PER_SM = 64
MAX_BLOCKS_PER_SM = 32
BLOCK_THREADS = 256  # Warp's default block_dim


def resident_warps(registers: int, block_threads: int = BLOCK_THREADS) -> int:
    """Warps an SM holds at once for a kernel of ``registers`` per thread, by its register file."""
    per_warp = -(-registers * 32 // REGISTER_UNIT_PER_WARP) * REGISTER_UNIT_PER_WARP
    warps_per_block = -(-block_threads // 32)
    blocks = min(REGISTERS_PER_SM // (per_warp * warps_per_block), MAX_BLOCKS_PER_SM)
    return min(blocks * warps_per_block, MAX_WARPS_PER_SM)


def kernel_labels(kernels) -> dict[str, str]:
    """{mangled name: label} of ``kernels`` once compiled: a generic kernel's overloads are
    labelled by their generic arguments' element types, e.g. ``pair_contacts[float32]``."""
    labels = {}
    for kernel in kernels:
        if not kernel.is_generic:
            labels[kernel.get_mangled_name()] = kernel.key
            continue
        generic = {a.label for a in kernel.adj.args if getattr(a.type, "dtype", a.type) is Any}
        for overload in kernel.overloads.values():
            # the scalar types of the generic arguments' elements: float64 or float32 for the narrow phase
            elements = [getattr(a.type, "dtype", a.type) for a in overload.adj.args if a.label in generic]
            scalars = {getattr(t, "_wp_scalar_type_", t).__name__ for t in elements}  # a vector's, or the scalar itself
            labels[overload.get_mangled_name()] = f"{kernel.key}[{','.join(sorted(scalars))}]"
    return labels


def kernel_attributes(cubin: Path, labels: dict[str, str]) -> dict[str, dict[str, int]]:
    """{kernel label: {"registers", "stack_bytes"}} of the forward kernels in a cubin."""
    out: dict[str, dict[str, int]] = {}
    with open(cubin, "rb") as f:
        elf = ELFFile(f)
        symbols = [s.name for s in elf.get_section_by_name(".symtab").iter_symbols()]
        info = elf.get_section_by_name(".nv.info").data()
    at = 0
    while at < len(info):
        fmt, attr = info[at], info[at + 1]
        if fmt != EIFMT_SVAL:
            at += 4 if fmt in (0x02, 0x03) else 2
            continue
        size = int.from_bytes(info[at + 2:at + 4], "little")
        payload = info[at + 4:at + 4 + size]
        at += 4 + size
        if attr not in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE) or size != 8:
            continue
        name = symbols[int.from_bytes(payload[:4], "little")]
        if not name.endswith("_cuda_kernel_forward"):
            continue
        kernel = labels.get(name.removesuffix("_cuda_kernel_forward"), name)
        key = "registers" if attr == EIATTR_REGCOUNT else "stack_bytes"
        out.setdefault(kernel, {})[key] = int.from_bytes(payload[4:], "little")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability times 10 (default 90: H100, H200)")
    p.add_argument("--cap", action="append", default=[], metavar="KERNEL=N", help="compile KERNEL with cuda_max_registers=N")
    args = p.parse_args()
    caps = {}
    for item in args.cap:
        name, _, value = item.partition("=")
        if not value.isdigit():
            p.error(f"--cap {item!r}: expected KERNEL=N with N a number of registers")
        caps[name] = int(value)
    wp.config.quiet = True
    wp.init()
    modules = [importlib.import_module(f"warpdem.kernels.{name}") for name in MODULES]
    kernels = {k.key: k for m in modules for k in vars(m).values() if isinstance(k, wp.Kernel)}
    for name, registers in caps.items():
        if name not in kernels:
            p.error(f"--cap {name}: no such kernel (kernels: {', '.join(sorted(kernels))})")
        kernels[name].options["cuda_max_registers"] = registers
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for module in modules:
            for cubin in wp.compile_aot_module(module, arch=args.arch, module_dir=tmp, use_ptx=False):
                labels = kernel_labels(k for k in kernels.values() if k.module.name == module.__name__)
                for kernel, attrs in kernel_attributes(cubin, labels).items():
                    warps = resident_warps(attrs["registers"])
                    rows.append({"module": module.__name__.rsplit(".", 1)[1], "kernel": kernel, **attrs,
                                 "cap": caps.get(kernel), "resident_warps": warps, "occupancy": warps / MAX_WARPS_PER_SM})
    print(json.dumps({"warp": wp.config.version, "arch": args.arch, "block_threads": BLOCK_THREADS}))
    print("| kernel | registers | stack (B) | warps per SM | occupancy |")
    print("|---|---|---|---|---|")
    for r in rows:
        cap = f" (cap {r['cap']})" if r["cap"] else ""
        print(f"| {r['module']}.{r['kernel']} | {r['registers']}{cap} | {r['stack_bytes']} | {r['resident_warps']} | {r['occupancy']:.0%} |")


if __name__ == "__main__":
    main()
