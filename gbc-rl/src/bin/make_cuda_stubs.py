"""Empty stand-ins for the CUDA libraries the torch CUDA wheel links, so that the Python peers
of `bench-train` can `import torch` (CPU only) on a machine without CUDA.

The wheel in `.libtorch` is the CUDA build (libtorch_cpu alone cannot be had from PyPI); its
`_C` module loads libtorch_cuda, which needs cuBLAS, cuDNN, NCCL, ... at load time, and binds
some of their symbols immediately (with symbol versions). This writes, for every CUDA library
the wheel's shared objects need and this machine lacks, a shared object of that soname that
defines every symbol (and version) they import from it, each a no-op: nothing calls them while
torch runs on the CPU.

    python3 gbc-rl/src/bin/make_cuda_stubs.py [--torch .libtorch/torch] [--out /tmp/cudastubs]
    LD_LIBRARY_PATH=/tmp/cudastubs cargo run --release -p gbc-rl --bin bench-train -- ...

Needs `readelf` and a C compiler (`cc`).
"""

import argparse
import collections
import glob
import os
import re
import subprocess

CUDA = re.compile(r"^lib(cu|nccl|nvrtc|nvshmem|nvJit|nvToolsExt|nvml)")
CUDA_SYM = re.compile(r"^(cu|nccl|nvrtc|nvshmem|nvJit|nvml)")


def readelf(*args):
    return subprocess.run(["readelf", *args], capture_output=True, text=True, check=True).stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--torch", default=".libtorch/torch", help="the unpacked torch wheel")
    ap.add_argument("--out", default="/tmp/cudastubs", help="where the stubs go")
    args = ap.parse_args()
    objs = glob.glob(os.path.join(args.torch, "lib", "*.so*")) + glob.glob(
        os.path.join(args.torch, "*.so")
    )
    if not objs:
        raise SystemExit(f"{args.torch}: no shared objects (is the torch wheel unpacked there?)")
    os.makedirs(args.out, exist_ok=True)

    missing = set()
    for so in objs:
        ldd = subprocess.run(["ldd", so], capture_output=True, text=True).stdout
        missing |= {m.group(1) for m in re.finditer(r"^\s*(\S+) => not found", ldd, re.M)}
    missing = {m for m in missing if CUDA.match(m)}

    # Versioned imports name their library; unversioned ones go into every stub (harmless).
    versioned = collections.defaultdict(lambda: collections.defaultdict(dict))
    plain = {}
    for so in objs:
        ver2lib, cur = {}, None
        for line in readelf("-V", "-W", so).splitlines():
            m = re.search(r"File: (\S+)", line)
            if m:
                cur = m.group(1)
                continue
            m = re.search(r"Name: (\S+)", line)
            if m and cur:
                ver2lib[m.group(1)] = cur
        for line in readelf("--dyn-syms", "-W", so).splitlines():
            p = line.split()
            if len(p) < 8 or p[6] != "UND":
                continue
            name, kind = p[7], p[3]
            if "@" in name:
                sym, ver = name.split("@")[0], name.split("@")[-1]
                lib = ver2lib.get(ver)
                if lib in missing:
                    versioned[lib][ver][sym] = kind
            elif CUDA_SYM.match(name):
                plain[name] = kind

    def define(sym, kind):
        return f"char {sym}[64];\n" if kind == "OBJECT" else f"void {sym}(void) {{}}\n"

    for lib in sorted(missing):
        base = os.path.join(args.out, lib)
        syms = dict(plain)
        for ver_syms in versioned[lib].values():
            syms.update(ver_syms)
        with open(base + ".c", "w") as c:
            c.write("".join(define(s, k) for s, k in sorted(syms.items())))
        cmd = ["cc", "-shared", "-fPIC", "-o", base, base + ".c", f"-Wl,-soname,{lib}"]
        if versioned[lib]:
            versioned_syms = {s for v in versioned[lib].values() for s in v}
            with open(base + ".map", "w") as m:
                for i, (ver, vs) in enumerate(sorted(versioned[lib].items())):
                    # Unversioned extras ride in the first version node.
                    extra = [s for s in plain if s not in versioned_syms] if i == 0 else []
                    names = " ".join(f"{s};" for s in sorted(set(vs) | set(extra)))
                    m.write(f"{ver} {{ global: {names} }};\n")
            cmd.append(f"-Wl,--version-script,{base}.map")
        subprocess.run(cmd, check=True)
        print(f"{base}: {len(syms)} symbols")


if __name__ == "__main__":
    main()
