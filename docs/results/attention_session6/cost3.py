import time, numpy as np, cv2
cv2.setNumThreads(1)
d = np.load('data/attention/reach_frames.npz', allow_pickle=True)
rgb = d['rgb']; sift = cv2.SIFT_create(); T = time.thread_time
def tm(f, reps=7):
    ts = []
    for _ in range(reps):
        t0 = T(); f(); ts.append(T() - t0)
    return min(ts)
g = cv2.cvtColor(rgb[50, 0], cv2.COLOR_RGB2GRAY)
for _ in range(20): sift.detectAndCompute(g, None)
z = np.full((240, 320), 128, np.uint8)
noise = np.random.default_rng(0).integers(0, 255, (240, 320)).astype(np.uint8)
blur = cv2.GaussianBlur(g, (0, 0), 8)
print('textured frame: detect %.2f, dc %.2f ms, kp %d' % (1e3*tm(lambda: sift.detect(g, None)), 1e3*tm(lambda: sift.detectAndCompute(g, None)), len(sift.detect(g, None))))
print('flat: detect %.2f ms, kp %d' % (1e3*tm(lambda: sift.detect(z, None)), len(sift.detect(z, None))))
print('blurred frame: detect %.2f ms kp %d' % (1e3*tm(lambda: sift.detect(blur, None)), len(sift.detect(blur, None))))
print('noise: detect %.2f dc %.2f ms kp %d' % (1e3*tm(lambda: sift.detect(noise, None)), 1e3*tm(lambda: sift.detectAndCompute(noise, None)), len(sift.detect(noise, None))))
for (h, w) in ((240, 320), (120, 160), (60, 80), (200, 200), (100, 300), (160, 240)):
    zz = np.full((h, w), 128, np.uint8)
    print('flat', h, w, '%.2f ms' % (1e3*tm(lambda: sift.detect(zz, None))), 'gauss pyr only?')
