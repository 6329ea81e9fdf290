#!/usr/bin/env python3
"""Seeds fuzz/corpus/scene/ with the scenes, the bad scenes, and the scenes at a quarter
of their resolution (cells 4x larger), which pass the fuzzer's 64 MiB limit and so reach
the checks after the grid's. Run from the repository root."""
import glob
import os
import re
import shutil

out = "fuzz/corpus/scene"
os.makedirs(out, exist_ok=True)
for f in glob.glob("scenes/*.toml") + glob.glob("crates/powder-scene/tests/bad/*.toml"):
    shutil.copy(f, out)
for f in glob.glob("scenes/*.toml"):
    t = open(f).read()
    m = re.search(r"^resolution\s*=\s*\[(\d+),\s*(\d+),\s*(\d+)\]", t, re.M)
    c = re.search(r"^cell_size\s*=\s*([0-9.e-]+)", t, re.M)
    if m:
        r = [max(2, int(x) // 4) for x in m.groups()]
        t = t[: m.start()] + "resolution = [%d, %d, %d]" % tuple(r) + t[m.end():]
        if c:
            t = re.sub(r"^cell_size\s*=\s*[0-9.e-]+", "cell_size = %g" % (float(c.group(1)) * 4), t, count=1, flags=re.M)
        else:
            t = t.replace("[domain]", "[domain]\ncell_size = 0.04", 1)
    elif "[domain]" in t:
        t = t.replace("[domain]", "[domain]\nresolution = [16, 16, 16]\ncell_size = 0.04", 1)
    else:
        t = "[domain]\nresolution = [16, 16, 16]\ncell_size = 0.04\n" + t
    open(os.path.join(out, "small-" + os.path.basename(f)), "w").write(t)
