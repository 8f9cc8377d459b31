// ViSP's photometric visual servoing as a filter process for eigenservo's loop.
//
// The luminance feature, its interaction matrix and the Levenberg-Marquardt law
// are ViSP's own (vpFeatureLuminance, vpMatrix), as in ViSP's example
// photometricVisualServoingWithoutVpServo.cpp:
//   L = L_I(I*) J,  H = L^T L,  dq = -gain (mu diag(H) + H)^-1 L^T (I - I*),
// with L_I from vpFeatureLuminance at the desired image (one depth Z for all
// pixels: that is what ViSP 3.5's feature takes) and J the (6, m) camera twist
// per unit of the robot's DOF (ViSP's cVe eJe), given by the caller.
//
// Protocol (stdin -> stdout, native byte order):
//   in:  one text line "eigenservo-visp-luminance 1 H W m border px py u0 v0 Z gain mu"
//        then H*W bytes (the desired image, row major), then 6*m doubles (J, row major)
//   out: one line "ready N" (N = pixels used)
//   then repeatedly  in: H*W bytes (the current image)  out: one line of m numbers (dq)
//   EOF on stdin ends the process (status 0).  Errors: one line on stderr, status 1.

#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include <visp3/core/vpCameraParameters.h>
#include <visp3/core/vpColVector.h>
#include <visp3/core/vpImage.h>
#include <visp3/core/vpMatrix.h>
#include <visp3/visual_features/vpFeatureLuminance.h>

static bool read_exact(void *buf, size_t n) { return std::fread(buf, 1, n, stdin) == n; }

static int fail(const std::string &msg) {
  std::cerr << "visp_luminance: " << msg << std::endl;
  return 1;
}

int main() {
  std::string line;
  {
    int c;
    while ((c = std::fgetc(stdin)) != EOF && c != '\n')
      line.push_back(static_cast<char>(c));
    if (c == EOF)
      return fail("no header on stdin");
  }
  std::istringstream hdr(line);
  std::string magic;
  int version = 0;
  unsigned int h = 0, w = 0, m = 0, border = 0;
  double px = 0, py = 0, u0 = 0, v0 = 0, Z = 0, gain = 0, mu = 0;
  hdr >> magic >> version >> h >> w >> m >> border >> px >> py >> u0 >> v0 >> Z >> gain >> mu;
  if (!hdr || magic != "eigenservo-visp-luminance" || version != 1)
    return fail("bad header: " + line);
  if (m < 1 || m > 6 || h < 2 * border + 1 || w < 2 * border + 1 || Z <= 0 || px <= 0 || py <= 0)
    return fail("header values out of range: " + line);

  vpImage<unsigned char> I(h, w), Id(h, w);
  if (!read_exact(Id.bitmap, static_cast<size_t>(h) * w))
    return fail("short desired image");
  std::vector<double> jbuf(6 * m);
  if (!read_exact(jbuf.data(), jbuf.size() * sizeof(double)))
    return fail("short jacobian");
  vpMatrix J(6, m);
  for (unsigned int r = 0; r < 6; ++r)
    for (unsigned int c = 0; c < m; ++c)
      J[r][c] = jbuf[r * m + c];

  vpCameraParameters cam(px, py, u0, v0);
  vpFeatureLuminance sId, sI;
  sId.setCameraParameters(cam);
  sI.setCameraParameters(cam);
  sId.init(h, w, Z);
  sI.init(h, w, Z);
  sId.buildFrom(Id);

  vpMatrix Lsd;
  sId.interaction(Lsd);  // (N, 6) at the desired image
  vpMatrix L = Lsd * J;  // (N, m) over the robot's DOF
  vpMatrix H = L.AtA();
  vpMatrix damped = H;
  for (unsigned int i = 0; i < m; ++i)
    damped[i][i] += mu * H[i][i];
  vpMatrix K = damped.inverseByLU() * L.t();  // (m, N), constant: L is taken at I*

  std::printf("ready %u\n", L.getRows());
  std::fflush(stdout);

  vpColVector error;
  while (read_exact(I.bitmap, static_cast<size_t>(h) * w)) {
    sI.buildFrom(I);
    sI.error(sId, error);
    vpColVector dq = K * error;
    for (unsigned int i = 0; i < m; ++i)
      std::printf(i ? " %.17g" : "%.17g", -gain * dq[i]);
    std::printf("\n");
    std::fflush(stdout);
  }
  return 0;
}
