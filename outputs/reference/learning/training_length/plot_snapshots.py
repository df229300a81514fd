import json, glob, re, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
root = "outputs/reference/learning/runs"
fig, ax = plt.subplots(figsize=(6.4, 3.8))
for name, label, color in (("rddpg_snapclean_s0", "clean learning", "tab:blue"),
                           ("rddpg_snapdist_s0", "disturbed learning", "tab:red")):
    rows = []
    for f in sorted(glob.glob(f"{root}/{name}/snapshots/*.reflight.json")):
        ep = int(re.search(r"ep(\d+)", f).group(1)); r = json.load(open(f))
        rows.append((ep, 100 * r["clean"]["hit"], 100 * r["disturbed"]["hit"]))
    ep, c, d = zip(*rows)
    ax.plot(ep, c, "o--", color=color, alpha=0.6, label=f"{label}: re-flown clean")
    ax.plot(ep, d, "o-", color=color, label=f"{label}: re-flown disturbed")
ax.axhline(91.0, color="k", lw=0.8, ls=":", label="paper, exploiting (91.0 %)")
ax.set_xlabel("learning episodes"); ax.set_ylabel("hit on 500 fresh worlds (%)")
ax.set_title("Robust-DDPG seed 0: policy snapshots every 250 episodes")
ax.set_ylim(75, 100); ax.legend(fontsize=7, loc="lower left"); fig.tight_layout()
fig.savefig("outputs/reference/learning/training_length/snapshots_s0.png", dpi=120)
print(rows)
