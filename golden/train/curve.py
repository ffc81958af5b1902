"""Mean and median error per loop iteration (the paper's Fig. 7 curve) of an
`eval` output folder's iterations.csv, as a Markdown table (stdlib only).

    python curve.py heldout_eval > heldout_eval/curve.md
"""
import csv
import math
import statistics as st
import sys

rows = list(csv.DictReader(open(f"{sys.argv[1]}/iterations.csv")))
its = sorted({int(r["iteration"]) for r in rows})
print(f"Per loop iteration (1 = coarse, 2.. = refiner) over {len({r['id'] for r in rows})} images: "
      "e_R in degrees, e_t and e_f relative (docs/spec.md 7).\n")
print("| iteration | mean e_R | median e_R | mean e_t | median e_t | mean e_f | median e_f |")
print("|---:|---:|---:|---:|---:|---:|---:|")
for i in its:
    rr = [r for r in rows if int(r["iteration"]) == i]
    er = [float(r["e_r"]) * 180 / math.pi for r in rr]
    et = [float(r["e_t"]) for r in rr]
    ef = [float(r["e_f"]) for r in rr]
    print(f"| {i} | {st.mean(er):.2f} | {st.median(er):.2f} | {st.mean(et):.4f} | {st.median(et):.4f} | "
          f"{st.mean(ef):.4f} | {st.median(ef):.4f} |")
