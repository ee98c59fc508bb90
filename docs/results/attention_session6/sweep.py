import sys, json; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from vmtorch.experiments.attention_eval import build_detectors
which, every = sys.argv[1], int(sys.argv[2])
cfgs = json.loads(sys.argv[3])  # list of [budget_on, region, margin, frac]
fr, ref, hist, kp0, att, proj, pipe0 = setup(which)
like, roles = _like(fr, S), [str(r) for r in fr['roles']]
idx = list(range(0, len(fr['rgb']), every))
def run_cfg(c):
    d = {**S['detectors']}; d['keypoints'] = {**d['keypoints'], 'region': c[1], 'margin': c[2]}
    _, kp = build_detectors(ref, d, 0)
    p = AttentionPipeline(att, proj, hist, kp, {**S['attention'], 'budget_on': 'mask' if c[0] == 'full' else c[0], 'pixel_fraction': c[3]}, seed=0)
    p.budget = pipe0.budget; p.n_pixels = pipe0.budget.units(c[3] * pipe0.budget.measured_s)
    tot, proc, crop, hit, vis = [], [], [], [0, 0, 0], [0, 0, 0]
    for i in idx:
        best = None
        for _ in range(3):
            r = p.run(fr['rgb'][i], fr['q_proj'][i], 'full' if c[0] == 'full' else 'peripersonal', 'keypoints')
            best = r if best is None or r.total_s < best.total_s else best
        tot.append(best.total_s); proc.append(best.times_s['process']); crop.append(sum(best.crop_px) / 2 / 76800)
        for j in range(2):
            for k, role in enumerate(roles):
                b = fr['boxes'][i, j, k]
                if b[4] < 30: continue
                key = ('target', 'obstacle').index(role) if role in ('target', 'obstacle') else 2
                hit[key] += object_hits(best.detections[j][like[k]], b, 3, 4); vis[key] += 1
    return np.median(tot), np.median(proc), np.mean(crop), hit, vis
tf, pf, _, fh, vis = run_cfg(['full', 'mask', 0, 1.0])
print(which, 'frames', len(idx), 'vis', vis, 'full hits', fh, 'full %.2f ms' % (tf * 1e3), flush=True)
for c in cfgs:
    t, pr, cr, h, _ = run_cfg(c)
    print(f'{c}: crop {cr:.2f} process {pr/pf:.3f} of full, speed-up {tf/t:.2f}x | T {h[0]/fh[0]:.3f} O {h[1]/fh[1]:.3f} FP {h[2]/vis[2]:.3f} (full FP {fh[2]/vis[2]:.3f})', flush=True)
