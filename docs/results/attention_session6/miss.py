import sys; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from vmtorch.vision.attention import threshold_by_budget
which = sys.argv[1]; MODE = sys.argv[2] if len(sys.argv) > 2 else 'old'
fr, ref, hist, kp, att, proj, pipe = setup(which)
like, roles = _like(fr, S), [str(r) for r in fr['roles']]
n = len(fr['rgb'])
rows = []
for i in range(n):
    if MODE == 'suite':
        rr = pipe.run(fr['rgb'][i], fr['q_proj'][i], 'peripersonal', 'keypoints')
    else:
        lams = peri_landscapes(pipe, fr['q_proj'][i])
    for j in range(2):
        img = fr['rgb'][i, j]
        full = kp.detect(img)
        if MODE == 'suite':
            m = rr.masks[j]; att_d = rr.detections[j]
            if kp.region == 'crop':  # the processed box counts as the attended region
                _, (b0, b1, c0, c1) = kp.crop_box(m)
                m = np.zeros_like(m); m[b0:b1, c0:c1] = True
        else:
            m = threshold_by_budget(lams[j], pipe.n_pixels).mask
            att_d = kp.detect(img, m)
        for k, role in enumerate(roles):
            if role not in ('target', 'obstacle'): continue
            b = fr['boxes'][i, j, k]
            if b[4] < 30: continue
            u0, v0, u1, v1 = (int(x) for x in b[:4])
            fh = object_hits(full[role], b, 3, 4); ah = object_hits(att_d[role], b, 3, 4)
            def inbox(p):
                p = p.reshape(-1, 2)
                return p[(p[:,0]>=u0-3)&(p[:,0]<=u1+3)&(p[:,1]>=v0-3)&(p[:,1]<=v1+3)]
            fp = inbox(full[role].positives); ap = inbox(att_d[role].positives)
            fp_in = int(sum(m[int(round(y)), int(round(x))] for x, y in fp)) if len(fp) else 0
            boxm = m[v0:v1+1, u0:u1+1].mean()
            rows.append((i, j, role, fh, ah, len(fp), fp_in, len(ap), boxm, b[4], u0 <= 0 or v0 <= 0 or u1 >= 319 or v1 >= 239))
import collections
R = rows
for role in ('target', 'obstacle'):
    rr = [r for r in R if r[2] == role]
    fh = [r for r in rr if r[3]]
    miss = [r for r in fh if not r[4]]
    print(f'{which} {role}: visible {len(rr)}, full hits {len(fh)}, attended hits {sum(r[4] for r in rr)}, attended among full hits {sum(r[4] for r in fh)}, misses {len(miss)}')
    cat = collections.Counter()
    for r in miss:
        if r[8] < 0.05: cat['box outside mask (<5% inside)'] += 1
        elif r[6] < 4: cat['mask cuts: <4 of the full matches inside mask'] += 1
        else: cat['>=4 full matches inside mask, attended <4 (context/border)'] += 1
    print('   ', dict(cat))
    # among misses with partial box in mask: stats
    part = [r for r in miss if r[8] >= 0.05]
    if part:
        print('    partial: box-in-mask frac median %.2f, full matches in box median %d, of them in mask %d, attended in box %d' % (np.median([r[8] for r in part]), np.median([r[5] for r in part]), np.median([r[6] for r in part]), np.median([r[7] for r in part])))
    # attended extra hits not hit by full
    print('    attended hits where full missed:', sum(1 for r in rr if r[4] and not r[3]))
    # among full hits fully inside mask (boxm > 0.95): attended recall
    inside = [r for r in fh if r[8] > 0.95]
    print('    full hits with box >95%% in mask: %d, attended hits among them %d' % (len(inside), sum(r[4] for r in inside)))
    print('    border-cut objects among misses: %d' % sum(r[10] for r in miss))
np.save(f'/tmp/attention_miss_{which}.npy', np.array(R, dtype=object))
