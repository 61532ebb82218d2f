"""Loads a TorchScript policy exported by gbc-rl in Python's torch and compares its actions with
the Rust forward pass.

Usage: torchscript_in_python.py POLICY.pt IO.json
IO.json: {"inputs": [{"shape": [...], "dtype": "float32"|"bool", "data": [...]}, ...],
          "output_shape": [...], "output": [...]}
Prints one JSON line ({"max_abs_error": ..., "torch": ...}); exit status 0 when the error is
below 1e-5, 1 when it is not, 2 when torch cannot be imported.

The torch wheel this project provisions is the CUDA build. On a machine without the CUDA
libraries, `import torch` fails on the first missing one (libcudnn, libcublas, ...) although
nothing of CUDA runs on the CPU. Then this script builds link stubs into a temporary folder
(empty functions under each missing library's soname, with the symbol versions torch asks for,
found with ldd / nm / readelf) and runs itself again with them on LD_LIBRARY_PATH.
"""

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile


def torch_lib_dir():
    spec = importlib.util.find_spec("torch")
    if spec is None or not spec.submodule_search_locations:
        return None
    return os.path.join(list(spec.submodule_search_locations)[0], "lib")


def run(cmd, env=None):
    return subprocess.run(cmd, capture_output=True, text=True, env=env).stdout


def build_stubs(lib, out, extra_unversioned):
    libs = [os.path.join(lib, f) for f in os.listdir(lib) if ".so" in f]
    env = dict(os.environ, LD_LIBRARY_PATH=lib)
    missing, found = set(), set()
    for f in libs:
        ldd = run(["ldd", f], env)
        missing |= set(re.findall(r"^\s*(\S+) => not found", ldd, re.M))
        found |= set(re.findall(r"=> (/\S+)", ldd))
    # Every symbol the present libraries define; an unversioned undefined one outside this set
    # belongs to a missing library (which one does not matter to the loader).
    defined = set()
    for f in set(libs) | found:
        for line in run(["nm", "-D", "--defined-only", f]).splitlines():
            parts = line.split()
            if len(parts) >= 3:
                defined.add(parts[-1].split("@")[0])
    unversioned = set()
    # Version name -> the library that defines it, from each file's version-needs section.
    version_file = {}
    for f in libs:
        current = None
        for line in run(["readelf", "-V", "--wide", f]).splitlines():
            m = re.search(r"File: (\S+)", line)
            if m:
                current = m.group(1)
            m = re.search(r"Name: (\S+)", line)
            if m and current in missing:
                version_file[m.group(1)] = current
    symbols = {m: {} for m in missing}  # soname -> version -> names
    for f in libs:
        for line in run(["nm", "-D", "--undefined-only", "--with-symbol-versions", f]).splitlines():
            name = line.split()[-1]
            if "@" not in name:
                if name not in defined and not name.startswith("_"):
                    unversioned.add(name)
                continue
            sym, version = name.split("@", 1)
            version = version.lstrip("@")
            if version in version_file:
                symbols[version_file[version]].setdefault(version, set()).add(sym)
    # Unversioned ones (and any the loader still names) go into the first stub.
    if missing and (unversioned or extra_unversioned):
        first = sorted(missing)[0]
        symbols[first].setdefault(None, set()).update(unversioned | extra_unversioned)
    for soname in sorted(missing):
        src = os.path.join(out, soname + ".c")
        script = os.path.join(out, soname + ".map")
        with open(src, "w") as c, open(script, "w") as v:
            for k, (version, names) in enumerate(sorted(symbols[soname].items(), key=str)):
                node = version or "GBC_UNVERSIONED_%d" % k
                v.write("%s { global: %s };\n" % (node, "".join(n + "; " for n in sorted(names))))
                for n in sorted(names):
                    c.write("void %s(void) {}\n" % n)
        cmd = ["cc", "-shared", "-fPIC", "-o", os.path.join(out, soname), "-Wl,-soname," + soname, src]
        if symbols[soname]:
            cmd.append("-Wl,--version-script=" + script)
        subprocess.run(cmd, check=True)
    return missing


def import_with_stubs():
    """Runs this script again with stubs; returns its exit status."""
    lib = torch_lib_dir()
    if lib is None:
        print(json.dumps({"error": "no torch package on PYTHONPATH"}))
        return 2
    out = tempfile.mkdtemp(prefix="gbc-cuda-stubs-")
    try:
        extra = set()
        for _ in range(20):
            build_stubs(lib, out, extra)
            env = dict(os.environ, GBC_CUDA_STUBS=out)
            env["LD_LIBRARY_PATH"] = out + os.pathsep + os.environ.get("LD_LIBRARY_PATH", "")
            p = subprocess.run([sys.executable] + sys.argv, env=env, capture_output=True, text=True)
            m = re.search(r"undefined symbol: (\w+)", p.stdout + p.stderr)
            if p.returncode == 2 and m and m.group(1) not in extra:
                extra.add(m.group(1))
                continue
            sys.stdout.write(p.stdout)
            sys.stderr.write(p.stderr)
            return p.returncode
        return 2
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main():
    try:
        import torch
    except ImportError as e:
        if os.environ.get("GBC_CUDA_STUBS"):
            print(json.dumps({"error": str(e)}))
            return 2
        return import_with_stubs()
    module = torch.jit.load(sys.argv[1], map_location="cpu")
    with open(sys.argv[2]) as f:
        io = json.load(f)
    dtypes = {"float32": torch.float32, "bool": torch.bool}
    inputs = [torch.tensor(x["data"], dtype=dtypes[x["dtype"]]).reshape(x["shape"]) for x in io["inputs"]]
    with torch.no_grad():
        got = module(*inputs)
    want = torch.tensor(io["output"], dtype=torch.float32).reshape(io["output_shape"])
    if list(got.shape) != list(want.shape):
        print(json.dumps({"error": "shape %s, expected %s" % (list(got.shape), list(want.shape))}))
        return 1
    err = (got - want).abs().max().item()
    print(json.dumps({"max_abs_error": err, "torch": torch.__version__}))
    return 0 if err < 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
