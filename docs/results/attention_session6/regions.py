import numpy as np, cv2
def boxes_of(mask, mode, g):
    H, W = mask.shape
    if mode == 'bbox':
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        bx = [[cols[0], rows[0], cols[-1] + 1, rows[-1] + 1]]
    else:
        n, lab, st, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
        bx = [[st[k, 0], st[k, 1], st[k, 0] + st[k, 2], st[k, 1] + st[k, 3]] for k in range(1, n)]
    # grow by g, merge overlapping grown boxes
    gb = [[max(0, a - g), max(0, b - g), min(W, c + g), min(H, d + g)] for a, b, c, d in bx]
    core = [list(x) for x in bx]
    merged = True
    while merged and len(gb) > 1:
        merged = False
        for p in range(len(gb)):
            for q in range(p + 1, len(gb)):
                A, B = gb[p], gb[q]
                if A[0] < B[2] and B[0] < A[2] and A[1] < B[3] and B[1] < A[3]:
                    gb[p] = [min(A[0], B[0]), min(A[1], B[1]), max(A[2], B[2]), max(A[3], B[3])]
                    C, D = core[p], core[q]
                    core[p] = [min(C[0], D[0]), min(C[1], D[1]), max(C[2], D[2]), max(C[3], D[3])]
                    del gb[q], core[q]; merged = True; break
            if merged: break
    return gb, core
def feats(sift, gray, mask, mode='bbox', g=0, fill=False):
    pts, ds, area = [], [], 0
    for (u0, v0, u1, v1), (c0, r0, c1, r1) in zip(*boxes_of(mask, mode, g)):
        if fill:
            mm = np.zeros((v1 - v0, u1 - u0), np.uint8); mm[r0 - v0:r1 - v0, c0 - u0:c1 - u0] = 255
        else:
            mm = np.ascontiguousarray(mask[v0:v1, u0:u1]).view(np.uint8) * np.uint8(255)
        kps, d = sift.detectAndCompute(np.ascontiguousarray(gray[v0:v1, u0:u1]), mm)
        area += (v1 - v0) * (u1 - u0)
        if d is not None and len(kps):
            pts.append(np.array([k.pt for k in kps]) + [u0, v0]); ds.append(d)
    if not pts: return np.zeros((0, 2)), None, area
    return np.concatenate(pts), np.concatenate(ds), area
