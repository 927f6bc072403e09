// SPDX-License-Identifier: MIT
#include "synth/path_tracer.h"

#include <embree3/rtcore.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "core/error.h"
#include "synth/vec3f.h"

namespace p3d::synth {
namespace {

using namespace vec3f;
constexpr float kPi = 3.14159265358979f;

inline float luminance(const F3& c) { return 0.2126f * c[0] + 0.7152f * c[1] + 0.0722f * c[2]; }

// An orthonormal frame around n (Duff et al. 2017, "Building an orthonormal basis, revisited").
inline void frame(const F3& n, F3* t, F3* b) {
  const float sign = std::copysign(1.0f, n[2]);
  const float a = -1.0f / (sign + n[2]);
  const float bb = n[0] * n[1] * a;
  *t = {1.0f + sign * n[0] * n[0] * a, sign * bb, -sign * n[0]};
  *b = {bb, sign + n[1] * n[1] * a, -n[1]};
}

// PCG32 (O'Neill), one stream per pixel.
class Pcg32 {
 public:
  explicit Pcg32(uint64_t seed) {
    state_ = 0;
    next();
    state_ += seed;
    next();
  }
  uint32_t next() {
    const uint64_t old = state_;
    state_ = old * 6364136223846793005ull + 1442695040888963407ull;
    const uint32_t xorshifted = static_cast<uint32_t>(((old >> 18u) ^ old) >> 27u);
    const uint32_t rot = static_cast<uint32_t>(old >> 59u);
    return (xorshifted >> rot) | (xorshifted << ((32u - rot) & 31u));
  }
  float uniform() { return static_cast<float>(next() >> 8) * (1.0f / 16777216.0f); }

 private:
  uint64_t state_;
};

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

class OwnCaster final : public RayCaster {
 public:
  explicit OwnCaster(const TriangleScene& scene) : bvh_(scene) {}
  TriangleHit intersect(const F3& o, const F3& d, float t_min, float t_max) const override {
    return bvh_.intersect(o, d, t_min, t_max);
  }
  bool occluded(const F3& o, const F3& d, float t_min, float t_max) const override {
    return bvh_.occluded(o, d, t_min, t_max);
  }

 private:
  TriangleBvh bvh_;
};

class EmbreeCaster final : public RayCaster {
 public:
  explicit EmbreeCaster(const TriangleScene& scene) {
    // One build thread: Embree's parallel builders may order nodes differently from run to run.
    device_ = rtcNewDevice("threads=1");
    if (device_ == nullptr)
      throw std::runtime_error(str_cat("embree: cannot create a device (error ", rtcGetDeviceError(nullptr), ")"));
    scene_ = rtcNewScene(device_);
    rtcSetSceneBuildQuality(scene_, RTC_BUILD_QUALITY_HIGH);
    const size_t n = scene.num_triangles();
    if (n > 0) {
      RTCGeometry g = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
      auto* vb = static_cast<float*>(
          rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), 3 * n));
      auto* ib = static_cast<unsigned*>(
          rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), n));
      if (vb == nullptr || ib == nullptr)
        throw std::runtime_error(str_cat("embree: cannot allocate the geometry buffers of ", n, " triangles"));
      for (size_t i = 0; i < 3 * n; ++i)
        for (int a = 0; a < 3; ++a) vb[i * 3 + static_cast<size_t>(a)] = scene.vertices[i][static_cast<size_t>(a)];
      for (size_t i = 0; i < 3 * n; ++i) ib[i] = static_cast<unsigned>(i);
      rtcCommitGeometry(g);
      rtcAttachGeometry(scene_, g);
      rtcReleaseGeometry(g);
    }
    rtcCommitScene(scene_);
    if (const RTCError err = rtcGetDeviceError(device_); err != RTC_ERROR_NONE)
      throw std::runtime_error(str_cat("embree: scene build failed (error ", err, ")"));
  }
  ~EmbreeCaster() override {
    rtcReleaseScene(scene_);
    rtcReleaseDevice(device_);
  }
  EmbreeCaster(const EmbreeCaster&) = delete;
  EmbreeCaster& operator=(const EmbreeCaster&) = delete;

  TriangleHit intersect(const F3& o, const F3& d, float t_min, float t_max) const override {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    RTCRayHit rh;
    set_ray(rh.ray, o, d, t_min, t_max);
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    rtcIntersect1(scene_, &ctx, &rh);
    TriangleHit h;
    h.t = t_max;
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return h;
    h.t = rh.ray.tfar;
    h.triangle = static_cast<int32_t>(rh.hit.primID);
    h.b1 = rh.hit.u;  // Embree's u, v weigh vertices 1 and 2, as TriangleHit's b1, b2
    h.b2 = rh.hit.v;
    return h;
  }
  bool occluded(const F3& o, const F3& d, float t_min, float t_max) const override {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    RTCRay ray;
    set_ray(ray, o, d, t_min, t_max);
    rtcOccluded1(scene_, &ctx, &ray);
    return ray.tfar < 0;  // Embree sets tfar to -inf on a hit
  }

 private:
  static void set_ray(RTCRay& r, const F3& o, const F3& d, float t_min, float t_max) {
    r.org_x = o[0];
    r.org_y = o[1];
    r.org_z = o[2];
    r.dir_x = d[0];
    r.dir_y = d[1];
    r.dir_z = d[2];
    r.tnear = t_min;
    r.tfar = t_max;
    r.time = 0;
    r.mask = 0xFFFFFFFFu;
    r.id = 0;
    r.flags = 0;
  }
  RTCDevice device_ = nullptr;
  RTCScene scene_ = nullptr;
};

// Ray parameter at which (o, d) enters light l from its emitting side (inf when it does not).
float hit_light(const AreaLight& l, const F3& o, const F3& d) {
  constexpr float kInf = std::numeric_limits<float>::infinity();
  if (l.shape == AreaLight::Shape::kRectangle) {
    const F3 n = cross(l.edge_u, l.edge_v);
    const float dn = dot(d, n);
    if (dn >= 0) return kInf;  // parallel or from behind
    const float t = dot(sub(l.position, o), n) / dn;
    if (t <= 0) return kInf;
    const F3 q = sub(add(o, mul(d, t)), l.position);
    const float a = dot(q, l.edge_u) / dot(l.edge_u, l.edge_u), b = dot(q, l.edge_v) / dot(l.edge_v, l.edge_v);
    return a >= 0 && a <= 1 && b >= 0 && b <= 1 ? t : kInf;
  }
  const F3 oc = sub(o, l.position);
  const float a = dot(d, d), b = dot(oc, d), c = dot(oc, oc) - l.radius * l.radius;
  const float disc = b * b - a * c;
  if (disc < 0) return kInf;
  const float t = (-b - std::sqrt(disc)) / a;
  return t > 0 ? t : kInf;
}

float light_power(const AreaLight& l) {
  const F3 cr = cross(l.edge_u, l.edge_v);
  const float area = l.shape == AreaLight::Shape::kRectangle ? std::sqrt(dot(cr, cr)) : 4.0f * kPi * l.radius * l.radius;
  return luminance(l.radiance) * area;
}

// Light arriving at x (normal n) from light l along one sampled direction, divided by the
// sampling density, times cos at x: the estimator of the light's irradiance at x.
F3 sample_light_irradiance(const AreaLight& l, const RayCaster& caster, const F3& x, const F3& n, Pcg32& rng) {
  const float r1 = rng.uniform(), r2 = rng.uniform();
  F3 dir;
  float dist = 0, weight = 0;
  if (l.shape == AreaLight::Shape::kRectangle) {
    const F3 p = add(l.position, add(mul(l.edge_u, r1), mul(l.edge_v, r2)));
    const F3 cr = cross(l.edge_u, l.edge_v);
    const float area = std::sqrt(dot(cr, cr));
    const F3 to = sub(p, x);
    const float d2 = dot(to, to);
    dist = std::sqrt(d2);
    dir = mul(to, 1.0f / dist);
    const float cos_l = -dot(dir, cr) / area;
    if (cos_l <= 0) return {0, 0, 0};
    weight = cos_l * area / d2;  // 1 / pdf in solid angle
  } else {
    // Uniform in the cone of directions the sphere subtends (its visible cap).
    const F3 to_c = sub(l.position, x);
    const float dc2 = dot(to_c, to_c);
    if (dc2 <= l.radius * l.radius) return {0, 0, 0};
    const float dc = std::sqrt(dc2);
    const F3 w = mul(to_c, 1.0f / dc);
    const float cos_max = std::sqrt(std::max(0.0f, 1.0f - l.radius * l.radius / dc2));
    const float cos_t = 1.0f - r1 * (1.0f - cos_max), sin_t = std::sqrt(std::max(0.0f, 1.0f - cos_t * cos_t));
    const float phi = 2.0f * kPi * r2;
    F3 t, b;
    frame(w, &t, &b);
    dir = add(add(mul(t, sin_t * std::cos(phi)), mul(b, sin_t * std::sin(phi))), mul(w, cos_t));
    // Distance to the sphere along dir (the near root).
    const float bq = dot(dir, to_c), disc = bq * bq - (dc2 - l.radius * l.radius);
    dist = bq - std::sqrt(std::max(0.0f, disc));
    weight = 2.0f * kPi * (1.0f - cos_max);
  }
  const float cos_x = dot(n, dir);
  if (cos_x <= 0 || dist <= 1e-4f) return {0, 0, 0};
  const F3 lifted = add(x, mul(n, 1e-3f));
  if (caster.occluded(lifted, dir, 1e-4f, dist * 0.999f)) return {0, 0, 0};
  return mul(l.radiance, cos_x * weight);
}

struct PixelGuide {
  F3 position{0, 0, 0}, normal{0, 0, 0};
  int64_t key = -1;  ///< surface identity: -2 light, -1 nothing, else semantic * 2^32 + instance
};

}  // namespace

std::unique_ptr<RayCaster> RayCaster::own(const TriangleScene& scene) { return std::make_unique<OwnCaster>(scene); }
std::unique_ptr<RayCaster> RayCaster::embree(const TriangleScene& scene) {
  return std::make_unique<EmbreeCaster>(scene);
}

RadianceImage path_trace_radiance(const TriangleScene& scene, const std::vector<AreaLight>& lights, const RayCaster& caster,
                                  const geometry::Intrinsics& k, const geometry::Mat4& m, const PathTraceOptions& opt,
                                  uint64_t seed) {
  P3D_CHECK_INPUT(opt.samples_per_pixel >= 1 && opt.max_bounces >= 1 && opt.denoise_passes >= 0,
                  "path tracer: samples per pixel and bounces must be >= 1, denoise passes >= 0");
  const int W = k.width, H = k.height;
  const size_t np = static_cast<size_t>(W) * H;
  const F3 origin{static_cast<float>(m[3]), static_cast<float>(m[7]), static_cast<float>(m[11])};
  // Light choice at bounce vertices: by power (a CDF over the lights).
  std::vector<float> cdf;
  float total_power = 0;
  for (const AreaLight& l : lights) cdf.push_back(total_power += light_power(l));

  std::vector<F3> irradiance(np, F3{0, 0, 0}), albedo(np, F3{0, 0, 0}), emitted(np, F3{0, 0, 0});
  std::vector<float> variance(np, 0.0f);
  std::vector<PixelGuide> guide(np);
  parallel_for(H, opt.threads, [&](int64_t v0, int64_t v1) {
    for (int64_t v = v0; v < v1; ++v)
      for (int u = 0; u < W; ++u) {
        const size_t p = static_cast<size_t>(v) * W + u;
        Pcg32 rng(splitmix64(seed ^ splitmix64(p + 1)));
        F3 sum_e{0, 0, 0}, sum_a{0, 0, 0}, sum_emit{0, 0, 0};
        double sum_l = 0, sum_l2 = 0;
        int surface_samples = 0;
        for (int s = 0; s < opt.samples_per_pixel; ++s) {
          // Sample 0 looks through the pixel centre (it also fills the denoiser's guide).
          const float ju = s == 0 ? 0.0f : rng.uniform() - 0.5f, jv = s == 0 ? 0.0f : rng.uniform() - 0.5f;
          const double cx = (u + ju - k.cx) / k.fx, cy = (static_cast<double>(v) + jv - k.cy) / k.fy;
          F3 dir{static_cast<float>(m[0] * cx + m[1] * cy + m[2]), static_cast<float>(m[4] * cx + m[5] * cy + m[6]),
                 static_cast<float>(m[8] * cx + m[9] * cy + m[10])};
          TriangleHit h = caster.intersect(origin, dir, 1e-4f, 1e4f);
          float t_light = std::numeric_limits<float>::infinity();
          const AreaLight* seen = nullptr;
          for (const AreaLight& l : lights) {
            const float t = hit_light(l, origin, dir);
            if (t < t_light) {
              t_light = t;
              seen = &l;
            }
          }
          if (seen && (h.triangle < 0 || t_light < h.t)) {
            sum_emit = add(sum_emit, seen->radiance);
            if (s == 0) guide[p].key = -2;
            continue;
          }
          if (h.triangle < 0) continue;
          const size_t tri = static_cast<size_t>(h.triangle);
          const F3* tv = &scene.vertices[tri * 3];
          F3 n = normalized(cross(sub(tv[1], tv[0]), sub(tv[2], tv[0])));
          if (dot(n, dir) > 0) n = mul(n, -1.0f);
          F3 x = add(origin, mul(dir, h.t));
          const F3 a0 = surface_albedo(scene, h, x, n);
          if (s == 0) {
            guide[p].position = x;
            guide[p].normal = n;
            guide[p].key = static_cast<int64_t>(scene.semantic[tri]) * (int64_t{1} << 32) + scene.instance[tri];
          }
          // Irradiance at the camera hit, demodulated (its albedo is multiplied back after the
          // filter): E0 = D0 + a1 (D1 + a2 (D2 + ...)), D = direct irradiance by next-event
          // estimation, a = albedo of the bounce vertices (cosine-weighted bounces cancel cos/pi).
          F3 e{0, 0, 0}, throughput{1, 1, 1};
          F3 xn = n;
          for (int bounce = 0; bounce < opt.max_bounces; ++bounce) {
            // Direct light at the camera hit from every light (rooms have a handful: far less
            // visible noise than picking one); at bounce vertices from one light drawn by power
            // (their noise is filtered away), which halves the shadow rays of a path.
            if (bounce == 0) {
              for (const AreaLight& l : lights) e = add(e, sample_light_irradiance(l, caster, x, xn, rng));
            } else if (total_power > 0) {
              const float pick = rng.uniform() * total_power;
              const size_t li = std::min(lights.size() - 1, static_cast<size_t>(std::upper_bound(cdf.begin(), cdf.end(), pick) - cdf.begin()));
              const float prob = (cdf[li] - (li ? cdf[li - 1] : 0.0f)) / total_power;
              F3 d = sample_light_irradiance(lights[li], caster, x, xn, rng);
              for (int c = 0; c < 3; ++c) d[c] *= throughput[c] / prob;
              const float lum = luminance(d);  // fireflies: bounce contributions clamped
              if (lum > opt.max_sample_radiance) d = mul(d, opt.max_sample_radiance / lum);
              e = add(e, d);
            }
            if (bounce + 1 == opt.max_bounces) break;
            const float r1 = rng.uniform(), r2 = rng.uniform();
            const float rr = std::sqrt(r1), phi = 2.0f * kPi * r2;
            F3 t, b;
            frame(xn, &t, &b);
            const F3 nd = normalized(add(add(mul(t, rr * std::cos(phi)), mul(b, rr * std::sin(phi))),
                                         mul(xn, std::sqrt(std::max(0.0f, 1.0f - r1)))));
            const F3 start = add(x, mul(xn, 1e-3f));
            const TriangleHit h2 = caster.intersect(start, nd, 1e-4f, 1e4f);
            if (h2.triangle < 0) break;
            const size_t tri2 = static_cast<size_t>(h2.triangle);
            const F3* tv2 = &scene.vertices[tri2 * 3];
            F3 n2 = normalized(cross(sub(tv2[1], tv2[0]), sub(tv2[2], tv2[0])));
            if (dot(n2, nd) > 0) n2 = mul(n2, -1.0f);
            const F3 x2 = add(start, mul(nd, h2.t));
            const F3 a2 = surface_albedo(scene, h2, x2, n2);
            for (int c = 0; c < 3; ++c) throughput[c] *= a2[c];
            if (bounce >= 1) {  // Russian roulette from the second bounce on
              const float q = std::min(0.95f, std::max({throughput[0], throughput[1], throughput[2]}));
              if (rng.uniform() >= q) break;
              throughput = mul(throughput, 1.0f / q);
            }
            x = x2;
            xn = n2;
          }
          sum_e = add(sum_e, e);
          sum_a = add(sum_a, a0);
          const double l = luminance(e);
          sum_l += l;
          sum_l2 += l * l;
          ++surface_samples;
        }
        const float inv = 1.0f / static_cast<float>(opt.samples_per_pixel);
        emitted[p] = mul(sum_emit, inv);
        if (surface_samples > 0) {
          const float is = 1.0f / static_cast<float>(surface_samples);
          irradiance[p] = mul(sum_e, is);
          // Albedo weighted by the share of samples that hit a surface (edges against lights).
          albedo[p] = mul(sum_a, inv);
          const double mean = sum_l / surface_samples;
          variance[p] = static_cast<float>(std::max(0.0, sum_l2 / surface_samples - mean * mean) / surface_samples);
        }
      }
  });

  // Edge-avoiding a-trous filter of the irradiance (B3-spline taps at strides 1, 2, 4, ...):
  // a neighbour counts where it is the same surface (key), faces the same way (normal), lies on
  // the pixel's tangent plane and its irradiance is within a few standard deviations.
  const float kTaps[5] = {1.0f / 16, 1.0f / 4, 3.0f / 8, 1.0f / 4, 1.0f / 16};
  std::vector<F3> next(np);
  std::vector<float> next_var(np);
  // The luminance test uses the variance blurred over 3x3 pixels of the same surface, so a pixel
  // whose samples all agree by chance (e.g. all in shadow) is not kept as an outlier.
  auto blurred_variance = [&](size_t p, int64_t v, int u) {
    float sum = 0, wsum = 0;
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int64_t qv = v + dy;
        const int qu = u + dx;
        if (qv < 0 || qv >= H || qu < 0 || qu >= W) continue;
        const size_t q = static_cast<size_t>(qv) * W + qu;
        if (guide[q].key != guide[p].key) continue;
        const float w = (dx == 0 ? 2.0f : 1.0f) * (dy == 0 ? 2.0f : 1.0f);
        sum += w * variance[q];
        wsum += w;
      }
    return sum / wsum;
  };
  for (int pass = 0; pass < opt.denoise_passes; ++pass) {
    const int stride = 1 << pass;
    parallel_for(H, opt.threads, [&](int64_t v0, int64_t v1) {
      for (int64_t v = v0; v < v1; ++v)
        for (int u = 0; u < W; ++u) {
          const size_t p = static_cast<size_t>(v) * W + u;
          const PixelGuide& gp = guide[p];
          if (gp.key < 0) {
            next[p] = irradiance[p];
            next_var[p] = variance[p];
            continue;
          }
          const float lp = luminance(irradiance[p]);
          const float sigma_l = 4.0f * std::sqrt(blurred_variance(p, v, u)) + 0.05f * lp + 1e-6f;
          // Plane tolerance grows with the distance and the stride (metres).
          const float dist = std::sqrt(dot(sub(gp.position, origin), sub(gp.position, origin)));
          const float plane_tol = 0.004f * dist * static_cast<float>(stride) + 1e-3f;
          F3 acc{0, 0, 0};
          float wsum = 0, vsum = 0;
          for (int dy = -2; dy <= 2; ++dy) {
            const int64_t qv = v + dy * stride;
            if (qv < 0 || qv >= H) continue;
            for (int dx = -2; dx <= 2; ++dx) {
              const int qu = u + dx * stride;
              if (qu < 0 || qu >= W) continue;
              const size_t q = static_cast<size_t>(qv) * W + qu;
              const PixelGuide& gq = guide[q];
              if (gq.key != gp.key) continue;
              const float nn = dot(gp.normal, gq.normal);
              if (nn < 0.9f) continue;
              const float plane = std::abs(dot(gp.normal, sub(gq.position, gp.position)));
              float w = kTaps[dx + 2] * kTaps[dy + 2] * std::pow(nn, 32.0f) * std::exp(-plane / plane_tol) *
                        std::exp(-std::abs(luminance(irradiance[q]) - lp) / sigma_l);
              if (q == p) w = kTaps[2] * kTaps[2];
              acc = add(acc, mul(irradiance[q], w));
              wsum += w;
              vsum += w * w * variance[q];
            }
          }
          next[p] = mul(acc, 1.0f / wsum);
          next_var[p] = vsum / (wsum * wsum);
        }
    });
    irradiance.swap(next);
    variance.swap(next_var);
  }

  RadianceImage out;
  out.width = W;
  out.height = H;
  out.radiance.resize(np);
  out.surface.resize(np);
  for (size_t p = 0; p < np; ++p) {
    for (int c = 0; c < 3; ++c) out.radiance[p][c] = albedo[p][c] * irradiance[p][c] / kPi + emitted[p][c];
    out.surface[p] = guide[p].key >= 0;
  }
  return out;
}

io::Image8 path_trace_view(const TriangleScene& scene, const std::vector<AreaLight>& lights, const RayCaster& caster,
                           const geometry::Intrinsics& k, const geometry::Mat4& m, const PathTraceOptions& opt,
                           uint64_t seed) {
  const RadianceImage img = path_trace_radiance(scene, lights, caster, k, m, opt, seed);
  const std::vector<F3>& radiance = img.radiance;
  const size_t np = radiance.size();
  // Exposure to the mean luminance `key` of the surfaces, a soft shoulder, gamma 2.2.
  double mean = 0;
  int64_t counted = 0;
  for (size_t p = 0; p < np; ++p)
    if (img.surface[p]) {
      mean += luminance(radiance[p]);
      ++counted;
    }
  mean = counted ? mean / counted : 0.0;
  const float scale = mean > 0 ? static_cast<float>(opt.key / mean) : 1.0f;
  constexpr float kWhite2 = 4.0f * 4.0f;
  io::Image8 out(img.width, img.height, 3);
  for (size_t p = 0; p < np; ++p)
    for (int c = 0; c < 3; ++c) {
      const float x = radiance[p][c] * scale;
      const float mapped = std::min(1.0f, x * (1.0f + x / kWhite2) / (1.0f + x));
      out.data[p * 3 + static_cast<size_t>(c)] = static_cast<uint8_t>(std::lround(255.0 * std::pow(mapped, 1.0 / 2.2)));
    }
  return out;
}

}  // namespace p3d::synth
