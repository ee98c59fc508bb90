import sys; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from vmtorch.vision.attention import threshold_by_budget
from vmtorch.vision.detectors import MultiKeypointDetector
which = sys.argv[1]; fracs = [0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7]
fr, ref, hist, kp, att, proj, pipe = setup(which)
like, roles = _like(fr, S), [str(r) for r in fr['roles']]
n = len(fr['rgb'])
nocrop = MultiKeypointDetector({k: v for k, v in zip(['target','obstacle'], [None, None])}, crop=False) if False else None
import copy
kp_nc = copy.copy(kp); kp_nc.crop = False
HW = 76800
res = {f: {'full': [0,0,0], 'nocrop': [0,0,0], 'bbox': [0,0,0], 'bboxfull': [0,0,0]} for f in fracs}
vis = [0, 0, 0]; fullhit = [0, 0, 0]
areas = {f: [] for f in fracs}
for i in range(n):
    lams = peri_landscapes(pipe, fr['q_proj'][i])
    for j in range(2):
        img = fr['rgb'][i, j]
        dfull = kp.detect(img)
        for f in fracs:
            m = threshold_by_budget(lams[j], int(f * HW)).mask
            rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
            bb = np.zeros_like(m); bb[rows[0]:rows[-1]+1, cols[0]:cols[-1]+1] = True
            areas[f].append((m.mean(), bb.mean()))
            d_nc = kp_nc.detect(img, m); d_bb = kp.detect(img, m); d_bbf = kp.detect(img, bb)
            for k, role in enumerate(roles):
                b = fr['boxes'][i, j, k]
                if b[4] < 30: continue
                key = ('target', 'obstacle').index(role) if role in ('target', 'obstacle') else 2
                L = like[k]
                for name, d in (('nocrop', d_nc), ('bbox', d_bb), ('bboxfull', d_bbf)):
                    res[f][name][key] += object_hits(d[L], b, 3, 4)
                if f == fracs[0]:
                    vis[key] += 1; fullhit[key] += object_hits(dfull[L], b, 3, 4)
print(which, 'visible', vis, 'full hits', fullhit)
for f in fracs:
    a = np.array(areas[f]).mean(0)
    print(f'frac {f}: mask {a[0]:.2f} bbox {a[1]:.2f} |', ' | '.join(f'{nm}: T {res[f][nm][0]/fullhit[0]:.3f} O {res[f][nm][1]/fullhit[1]:.3f} FP {res[f][nm][2]/vis[2]:.3f}' for nm in ('nocrop', 'bbox', 'bboxfull')))
