// Baseline for `spherevs bench`: the time of one control step of ViSP's vpServo on the same tasks
// as spherevs's step (moments -> s -> v for 3 DOF; s and theta u -> v for 6 DOF), with the law (19)
// v = -lambda L^+ (s - s*) and L at the current features (vpServo::CURRENT, PSEUDO_INVERSE).
// Build (where Debian's libvisp-dev is installed): see bench/Makefile. Prints one JSON line.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpThetaUVector.h>
#include <visp3/visual_features/vpFeatureThetaU.h>
#include <visp3/visual_features/vpGenericFeature.h>
#include <visp3/vs/vpServo.h>

static void s_from_moments(const double mp[5], double px, double py, double u0, double v0, double s[3]) {
  // eq (20) then eq (16) (perspective), the paper's h2 (13)
  double gx = (mp[0] - u0) / px, gy = (mp[1] - v0) / py;
  double n20 = mp[2] / (px * px), n11 = mp[3] / (px * py), n02 = mp[4] / (py * py);
  double num = gx * gx + gy * gy;
  double h2 = num / (4 * n20 * gy * gy + 4 * n02 * gx * gx - 8 * n11 * gx * gy);
  double h1 = std::sqrt(h2 + 1);
  s[0] = gx * h2 / h1; s[1] = gy * h2 / h1; s[2] = h1;
}

static void set_Ls(vpGenericFeature &f, const double s[3], double R) {
  vpMatrix L(3, 6);
  for (int i = 0; i < 3; i++) L[i][i] = -1.0 / R;
  L[0][4] = -s[2]; L[0][5] = s[1]; L[1][3] = s[2]; L[1][5] = -s[0]; L[2][3] = -s[1]; L[2][4] = s[0];
  f.setInteractionMatrix(L);
  f.set_s(s[0], s[1], s[2]);
}

static void configure(vpServo &task) {
  // the law (19): eye-in-hand, L at the current features, pseudo-inverse, lambda = 0.5
  task.setServo(vpServo::EYEINHAND_CAMERA);
  task.setInteractionMatrixType(vpServo::CURRENT, vpServo::PSEUDO_INVERSE);
  task.setLambda(0.5);
}

int main() {
  const double R = 0.02, px = 800, py = 800, u0 = 320, v0 = 240;
  // pixel moments of a sphere at (0.12, -0.08, 0.8) (computed by spherevs.projection.pixel_moments)
  const double mp[5] = {440.0750469043152, 159.94996873045656, 102.31535422585354, -1.5018767592785838,
                        101.06379025978805};
  const int n = 200000;
  double out3, out6;
  {
    vpServo task;
    configure(task);
    vpGenericFeature s(3), sd(3);
    sd.set_s(0, 0, 20);
    task.addFeature(s, sd);
    vpColVector v;
    double acc = 0, ss[3];
    auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < n; k++) {
      s_from_moments(mp, px, py, u0, v0, ss);
      set_Ls(s, ss, R);
      v = task.computeControlLaw();
      acc += v[0];
    }
    auto t1 = std::chrono::steady_clock::now();
    out3 = std::chrono::duration<double, std::micro>(t1 - t0).count() / n;
    if (acc == 12345.0) std::printf("#");
  }
  {
    vpServo task;
    configure(task);
    vpGenericFeature s(3), sd(3);
    sd.set_s(0, 0, 20);
    vpHomogeneousMatrix cdMc(0.01, -0.02, 0.03, 0.1, -0.2, 0.3);
    vpFeatureThetaU tu(vpFeatureThetaU::cdRc), tud(vpFeatureThetaU::cdRc);
    task.addFeature(s, sd);
    task.addFeature(tu, tud);
    vpColVector v;
    double acc = 0, ss[3];
    auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < n; k++) {
      s_from_moments(mp, px, py, u0, v0, ss);
      set_Ls(s, ss, R);
      tu.buildFrom(cdMc);
      v = task.computeControlLaw();
      acc += v[0];
    }
    auto t1 = std::chrono::steady_clock::now();
    out6 = std::chrono::duration<double, std::micro>(t1 - t0).count() / n;
    if (acc == 12345.0) std::printf("#");
  }
  std::printf("{\"3dof\": %.4f, \"6dof\": %.4f}\n", out3, out6);
  return 0;
}
