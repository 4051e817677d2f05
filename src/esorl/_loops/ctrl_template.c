/* esorl sampled controller: the generic structure (C99, libm only, no allocation).
 *
 * This file is the template of esorl's C export (esorl._loops.ccode): the generator prepends the
 * experiment's header (sizes, constants and the plant's and basis's functions printed by sympy's
 * C99 code printer) and appends nothing. It is the same discretisation as esorl.Controller.step
 * (esorl/_loops/sampled.py): u_k = eq. (27) from the state at t_k through the actuator model,
 * then RK4 sub-steps of the ESO (held scheme) and the learning laws with the eq. (16) switch
 * located by 60 bisections; or, discrete scheme, the zero-order-hold discrete ESO predicted over
 * the previous sample and corrected with y_k first (current-estimator form).
 *
 * State vector s (ESORL_NS doubles): x_hat (M), theta_v (L), theta_c (L), Gamma (L*L, row-major),
 * alpha (1: the discount of law "pi"; unused by the paper's law).
 */

#define IX_XHAT 0
#define IX_TV (ESORL_M)
#define IX_TC (ESORL_M + ESORL_L)
#define IX_G (ESORL_M + 2 * ESORL_L)
#define IX_A (ESORL_M + 2 * ESORL_L + ESORL_L * ESORL_L)
#define BISECTIONS 60

/* ---------------------------------------------------------------- small linear algebra */
static double dot(const double *a, const double *b, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

#if !ESORL_FROZEN
/* x' A x (A row-major n x n) */
static double quad(const double *x, const double *A, int n) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) {
    double r = 0.0;
    for (int j = 0; j < n; ++j) r += A[i * n + j] * x[j];
    s += x[i] * r;
  }
  return s;
}

#endif

#if (ESORL_LAW_PI && !ESORL_FROZEN) || ESORL_DISCRETE
/* Solve A x = b in place (A n x n row-major, destroyed; b becomes x): LU with partial pivoting.
 * Returns 0, or 1 for an exactly singular pivot. */
static int lu_solve(double *A, double *b, int n, int nrhs) {
  for (int k = 0; k < n; ++k) {
    int p = k;
    double best = fabs(A[k * n + k]);
    for (int i = k + 1; i < n; ++i)
      if (fabs(A[i * n + k]) > best) best = fabs(A[i * n + k]), p = i;
    if (best == 0.0) return 1;
    if (p != k) {
      for (int j = 0; j < n; ++j) {
        double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t;
      }
      for (int j = 0; j < nrhs; ++j) {
        double t = b[k * nrhs + j]; b[k * nrhs + j] = b[p * nrhs + j]; b[p * nrhs + j] = t;
      }
    }
    for (int i = k + 1; i < n; ++i) {
      double f = A[i * n + k] / A[k * n + k];
      A[i * n + k] = f;
      for (int j = k + 1; j < n; ++j) A[i * n + j] -= f * A[k * n + j];
      for (int j = 0; j < nrhs; ++j) b[i * nrhs + j] -= f * b[k * nrhs + j];
    }
  }
  for (int k = n - 1; k >= 0; --k)
    for (int j = 0; j < nrhs; ++j) {
      double s = b[k * nrhs + j];
      for (int i = k + 1; i < n; ++i) s -= A[k * n + i] * b[i * nrhs + j];
      b[k * nrhs + j] = s / A[k * n + k];
    }
  return 0;
}

#endif

#if !ESORL_FROZEN
/* The largest eigenvalue of the symmetric part of G (L x L): cyclic Jacobi rotations. */
static double gamma_norm(const double *G) {
  enum { n = ESORL_L };
  double A[n * n];
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) A[i * n + j] = 0.5 * (G[i * n + j] + G[j * n + i]);
  for (int sweep = 0; sweep < 100; ++sweep) {
    double off = 0.0, diag = 0.0;
    for (int i = 0; i < n; ++i) {
      diag += A[i * n + i] * A[i * n + i];
      for (int j = i + 1; j < n; ++j) off += A[i * n + j] * A[i * n + j];
    }
    if (!(off > 1e-36 * diag)) break; /* also ends on NaN */
    for (int p = 0; p < n; ++p)
      for (int q = p + 1; q < n; ++q) {
        double apq = A[p * n + q];
        if (apq == 0.0) continue;
        double theta = (A[q * n + q] - A[p * n + p]) / (2.0 * apq);
        double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
        double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < n; ++k) { /* columns p, q */
          double akp = A[k * n + p], akq = A[k * n + q];
          A[k * n + p] = c * akp - s * akq;
          A[k * n + q] = s * akp + c * akq;
        }
        for (int k = 0; k < n; ++k) { /* rows p, q */
          double apk = A[p * n + k], aqk = A[q * n + k];
          A[p * n + k] = c * apk - s * aqk;
          A[q * n + k] = s * apk + c * aqk;
        }
      }
  }
  double mx = A[0];
  for (int i = 1; i < n; ++i) mx = A[i * n + i] > mx ? A[i * n + i] : mx;
  return mx;
}
#endif

/* ---------------------------------------------------------------- saturation, eq. (28) */
static double s_sat(double nu, double eps) {
  double a = fabs(nu);
  double mid = a + (a - 1.0) / eps - (a * a - 1.0) / (2.0 * eps);
  double out = a <= 1.0 ? a : (a <= 1.0 + eps ? mid : 1.0 + 0.5 * eps);
  double sg = nu > 0 ? 1.0 : (nu < 0 ? -1.0 : (nu == 0 ? 0.0 : nu));
  return sg * out;
}

static double saturate(double v, double bound, double eps) {
  if (isinf(bound)) return v;
  return bound * s_sat(v / bound, eps);
}

static double f0(const double *x) { return saturate(esorl_f0_raw(x), K_MF, K_NOM_SAT_EPS); }
static double g0(const double *x) { return saturate(esorl_g0_raw(x), K_MG, K_NOM_SAT_EPS); }

static void eso_output(const double *xhat, double *xbar) {
  for (int i = 0; i < ESORL_M; ++i) xbar[i] = saturate(xhat[i], K_MBOUND[i], K_SAT_EPS);
}

/* ---------------------------------------------------------------- learning (eq. (7), (15)-(17), (26)) */
typedef esorl_point_t point_data; /* a = phi_x (A x + B f0), b = phi_x B, g0, q = Q(x), phi */
typedef struct { double mu[ESORL_L], delta, rho, g_theta[ESORL_L], u0; } point_terms;

static void point_data_at(const double *x, point_data *d) {
  double J[ESORL_L * ESORL_N], drift[ESORL_N];
  esorl_phi_x(x, J);
  esorl_phi(x, d->phi);
  for (int i = 0; i < ESORL_N - 1; ++i) drift[i] = x[i + 1];
  drift[ESORL_N - 1] = f0(x) + g0(x) * 0.0;
  for (int i = 0; i < ESORL_L; ++i) {
    d->a[i] = dot(J + i * ESORL_N, drift, ESORL_N);
    d->b[i] = J[i * ESORL_N + ESORL_N - 1];
  }
  d->g0 = g0(x);
  d->q = esorl_Q(x);
}

#if !ESORL_FROZEN
static void terms_at(const point_data *d, const double *tv, const double *tc, const double *G,
                     point_terms *t) {
  double s = dot(d->b, tc, ESORL_L);
  double u0 = -0.5 / K_R * d->g0 * s;
  for (int i = 0; i < ESORL_L; ++i) t->mu[i] = d->a[i] + (d->g0 * u0) * d->b[i];
  t->delta = dot(tv, t->mu, ESORL_L) + d->q + K_R * u0 * u0;
  t->rho = 1.0 + K_GAMMA * quad(t->mu, G, ESORL_L);
  for (int i = 0; i < ESORL_L; ++i) t->g_theta[i] = (d->g0 * d->g0 / K_R) * s * d->b[i];
  t->u0 = u0;
}

#endif

/* the data points' constants of eq. (15)-(17) (Learner.with_grid_cache), once at init */
static void grid_init(esorl_ctrl_t *c) {
  for (int i = 0; i < ESORL_NP; ++i) point_data_at(K_POINTS + i * ESORL_N, &c->grid[i]);
}

#if !ESORL_FROZEN
/* w_i: N omega_i (the paper's 1 without point weights) */
#define WEIGHT(i) (ESORL_HAS_WEIGHTS ? (double)ESORL_NP * K_OMEGA[i] : 1.0)

/* dGamma/dt of eq. (16) at the trajectory point's terms */
static void gamma_law(const point_terms *t, const double *G, int active, double *dG) {
  double Gm[ESORL_L];
  for (int i = 0; i < ESORL_L; ++i) Gm[i] = dot(G + i * ESORL_L, t->mu, ESORL_L);
  for (int i = 0; i < ESORL_L; ++i)
    for (int j = 0; j < ESORL_L; ++j)
      dG[i * ESORL_L + j] =
          active ? K_BETA * G[i * ESORL_L + j] - K_LV1 * (Gm[i] * Gm[j]) / (t->rho * t->rho) : 0.0;
}

#if ESORL_LAW_PI
/* law "pi": policy evaluation Theta_v* of the actor at the discount alpha, and the gate. */
static void learning_derivative(const esorl_ctrl_t *c, const double *xb, const double *s,
                                int active, double *ds) {
  const point_data *grid = c->grid;
  point_terms gi_pi[ESORL_NP];
  const double *tv = s + IX_TV, *tc = s + IX_TC, *G = s + IX_G;
  double alpha = s[IX_A];
  double zero[ESORL_L] = {0};
  point_data dt_;
  point_terms tt, t0;
  point_data_at(xb, &dt_);
  terms_at(&dt_, zero, tc, G, &t0);
  double phit[ESORL_L];
  esorl_phi(xb, phit);
  for (int i = 0; i < ESORL_NP; ++i) terms_at(&grid[i], zero, tc, G, &gi_pi[i]);
  /* _pi_solve */
  double H[ESORL_L * ESORL_L], h[ESORL_L], mt[ESORL_L], mi[ESORL_L];
  for (int a = 0; a < ESORL_L; ++a) mt[a] = t0.mu[a] - alpha * phit[a];
  double ct = K_LV1 / t0.rho;
  for (int a = 0; a < ESORL_L; ++a) {
    h[a] = ct * t0.delta * mt[a];
    for (int b = 0; b < ESORL_L; ++b) H[a * ESORL_L + b] = ct * (mt[a] * mt[b]);
  }
  for (int i = 0; i < ESORL_NP; ++i) {
    double wi = ESORL_HAS_WEIGHTS ? K_LV2 * K_OMEGA[i] / gi_pi[i].rho
                                  : (K_LV2 / ESORL_NP) / gi_pi[i].rho;
    for (int a = 0; a < ESORL_L; ++a) mi[a] = gi_pi[i].mu[a] - alpha * grid[i].phi[a];
    for (int a = 0; a < ESORL_L; ++a) {
      h[a] += mi[a] * (wi * gi_pi[i].delta);
      for (int b = 0; b < ESORL_L; ++b) H[a * ESORL_L + b] += (mi[a] * wi) * mi[b];
    }
  }
  double tr = 0.0;
  for (int a = 0; a < ESORL_L; ++a) tr += H[a * ESORL_L + a];
  double ridge = 1e-10 * tr / ESORL_L;
  if (ESORL_HAS_WEIGHTS) ridge = fmax(ridge, 1e-30);
  double target[ESORL_L];
  for (int a = 0; a < ESORL_L; ++a) {
    H[a * ESORL_L + a] += ridge;
    target[a] = ridge * tc[a] - h[a];
  }
  if (lu_solve(H, target, ESORL_L, 1))
    for (int a = 0; a < ESORL_L; ++a) target[a] = NAN;
  for (int a = 0; a < ESORL_L; ++a) {
    ds[IX_TC + a] = -K_PI_RATE * (tc[a] - target[a]);
    ds[IX_TV + a] = -K_LC1 * (tv[a] - target[a]);
  }
  terms_at(&dt_, tv, tc, G, &tt);
  gamma_law(&tt, G, active, ds + IX_G);
  /* discount law: d alpha/dt = -kappa s alpha, s the gate of pi_lyapunov */
  /* pos: V_c(x^i) against the floor eta Vbar |x^i|^2, Vbar = sum|V_c| / sum|x|^2 over x^i != 0
     (positivity_floor: relative to V_c, so the test does not depend on the scale of the cost) */
  double ell = INFINITY, pos = INFINITY, vsum = 0.0, r2sum = 0.0;
  double Vc[ESORL_NP];
  for (int i = 0; i < ESORL_NP; ++i) {
    Vc[i] = dot(grid[i].phi, tc, ESORL_L);
    if (K_R2[i] > 0) {
      vsum += fabs(Vc[i]);
      r2sum += K_R2[i];
    }
  }
  double per_r2 = K_PI_ETA * fmax(vsum, 1e-300) / fmax(r2sum, 1e-300);
  for (int i = 0; i < ESORL_NP; ++i) {
    double r2 = K_R2[i];
    if (!(r2 > 0)) continue;
    double Vdot = dot(gi_pi[i].mu, tc, ESORL_L);
    double r = fmax(gi_pi[i].delta, 1e-300);
    ell = fmin(ell, (alpha * Vc[i] - Vdot) / r);
    pos = fmin(pos, Vc[i] / (per_r2 * r2));
  }
  double gate = fmin(ell / K_PI_MARGIN, pos - 1.0);
  gate = gate < 0.0 ? 0.0 : (gate > 1.0 ? 1.0 : gate);
  ds[IX_A] = -K_PI_KAPPA * gate * alpha;
}
#else
/* the paper's critic and actor laws, eq. (15)-(17) */
static void learning_derivative(const esorl_ctrl_t *c, const double *xb, const double *s,
                                int active, double *ds) {
  const point_data *grid = c->grid;
  point_terms gi_pa[ESORL_NP];
  const double *tv = s + IX_TV, *tc = s + IX_TC, *G = s + IX_G;
  point_data d;
  point_terms t;
  point_data_at(xb, &d);
  terms_at(&d, tv, tc, G, &t);
  double grid_sum[ESORL_L] = {0}, actor_grid[ESORL_L] = {0};
  for (int i = 0; i < ESORL_NP; ++i) {
    point_terms *g = &gi_pa[i];
    terms_at(&grid[i], tv, tc, G, g);
    double ratio = WEIGHT(i) * g->delta / g->rho;
    double ratio_v = WEIGHT(i) * dot(g->mu, tv, ESORL_L) / g->rho;
    for (int a = 0; a < ESORL_L; ++a) {
      grid_sum[a] += g->mu[a] * ratio;
      actor_grid[a] += g->g_theta[a] * ratio_v;
    }
  }
  double v[ESORL_L];
  for (int a = 0; a < ESORL_L; ++a)
    v[a] = -K_LV1 * t.mu[a] * (t.delta / t.rho) - (K_LV2 / ESORL_NP) * grid_sum[a];
  for (int a = 0; a < ESORL_L; ++a) ds[IX_TV + a] = dot(G + a * ESORL_L, v, ESORL_L);
  gamma_law(&t, G, active, ds + IX_G);
  double tmv = dot(t.mu, tv, ESORL_L);
  for (int a = 0; a < ESORL_L; ++a)
    ds[IX_TC + a] = -K_LC1 * (tc[a] - tv[a]) - K_LC2 * tc[a] +
                    K_LV1 / (4.0 * t.rho) * t.g_theta[a] * tmv +
                    K_LV2 / (4.0 * ESORL_NP) * actor_grid[a];
  ds[IX_A] = 0.0;
}
#endif
#endif /* !ESORL_FROZEN */

/* ---------------------------------------------------------------- the controller ODE */
/* ds/dt with y and u held; hold_xhat: the discrete scheme (only the learning laws run) */
static void derivative(const esorl_ctrl_t *c, const double *s, double y, double u, int active,
                       int hold_xhat, double *ds) {
  const double *xh = s + IX_XHAT;
  if (hold_xhat) {
    for (int i = 0; i < ESORL_M; ++i) ds[i] = 0.0;
  } else {
    double f = f0(xh), g = g0(xh);
    double e = y - xh[0];
    for (int i = 0; i < ESORL_M; ++i) {
      double chain = i < ESORL_M - 1 ? xh[i + 1] : 0.0;
      ds[i] = chain + K_LEPS[i] * e;
    }
    ds[ESORL_M - 2] += f + g * u;
  }
#if ESORL_FROZEN
  for (int i = ESORL_M; i < ESORL_NS; ++i) ds[i] = 0.0;
  (void)active;
  (void)c;
#else
  double xbar[ESORL_M];
  eso_output(xh, xbar);
  learning_derivative(c, xbar, s, active, ds);
#endif
}

static void rk4(const esorl_ctrl_t *c, const double *s, double y, double u, int active, int hold, double h,
                double *out) {
  double k1[ESORL_NS], k2[ESORL_NS], k3[ESORL_NS], k4[ESORL_NS], tmp[ESORL_NS];
  derivative(c, s, y, u, active, hold, k1);
  for (int i = 0; i < ESORL_NS; ++i) tmp[i] = s[i] + h / 2 * k1[i];
  derivative(c, tmp, y, u, active, hold, k2);
  for (int i = 0; i < ESORL_NS; ++i) tmp[i] = s[i] + h / 2 * k2[i];
  derivative(c, tmp, y, u, active, hold, k3);
  for (int i = 0; i < ESORL_NS; ++i) tmp[i] = s[i] + h * k3[i];
  derivative(c, tmp, y, u, active, hold, k4);
  for (int i = 0; i < ESORL_NS; ++i)
    out[i] = s[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

/* One RK4 sub-step with the eq. (16) switch (esorl._loops.sampled.switched_rk4). */
static void switched_rk4(const esorl_ctrl_t *c, double *s, int *active, double *t_gamma, double y, double u, double h,
                         double t, int hold) {
  double cand[ESORL_NS];
  rk4(c, s, y, u, *active, hold, h, cand);
#if !ESORL_FROZEN
  if (*active && gamma_norm(cand + IX_G) > K_GB) {
    double lo = 0.0, hi = 1.0, base[ESORL_NS], x[ESORL_NS];
    int phase = 1, k = 0;
    memcpy(base, s, sizeof base);
    while (phase != 3) {
      double mid = 0.5 * (lo + hi);
      int halving = phase == 1;
      rk4(c, halving ? s : base, y, u, halving, hold, (halving ? mid : 1.0 - lo) * h, x);
      int below = halving && !(gamma_norm(x + IX_G) > K_GB);
      if (halving) k += 1;
      if (below) memcpy(base, x, sizeof base);
      int last = halving && k == BISECTIONS;
      if (last) {
        double sc = K_GB / gamma_norm(base + IX_G);
        for (int i = 0; i < ESORL_L * ESORL_L; ++i) base[IX_G + i] *= sc;
      }
      phase = halving ? (last ? 2 : 1) : 3;
      if (below) lo = mid;
      else if (halving) hi = mid;
    }
    memcpy(s, x, sizeof x);
    *active = 0;
    *t_gamma = t + lo * h;
    return;
  }
#else
  (void)t; (void)t_gamma;
#endif
  memcpy(s, cand, sizeof cand);
}

/* ---------------------------------------------------------------- discrete ESO */
#if ESORL_DISCRETE
static void matmul(const double *A, const double *B, double *C, int n) {
  double T[ESORL_M * ESORL_M];
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double s = 0.0;
      for (int k = 0; k < n; ++k) s += A[i * n + k] * B[k * n + j];
      T[i * n + j] = s;
    }
  memcpy(C, T, sizeof(double) * n * n);
}

/* exp(A) by scaling and squaring of the degree-13 Pade approximant (Higham 2005) */
static void expm(const double *A0, double *E) {
  enum { n = ESORL_M };
  static const double b[14] = {64764752532480000., 32382376266240000., 7771770303897600.,
                               1187353796428800.,  129060195264000.,   10559470521600.,
                               670442572800.,      33522128640.,       1323241920.,
                               40840800.,          960960.,            16380.,
                               182.,               1.};
  double A[n * n], A2[n * n], A4[n * n], A6[n * n], U[n * n], V[n * n], T[n * n];
  double norm = 0.0;
  for (int j = 0; j < n; ++j) {
    double c = 0.0;
    for (int i = 0; i < n; ++i) c += fabs(A0[i * n + j]);
    norm = fmax(norm, c);
  }
  int sq = 0;
  if (norm > 5.371920351148152) sq = (int)ceil(log2(norm / 5.371920351148152));
  double scale = ldexp(1.0, -sq);
  for (int i = 0; i < n * n; ++i) A[i] = A0[i] * scale;
  matmul(A, A, A2, n);
  matmul(A2, A2, A4, n);
  matmul(A2, A4, A6, n);
  for (int i = 0; i < n * n; ++i) T[i] = b[13] * A6[i] + b[11] * A4[i] + b[9] * A2[i];
  matmul(A6, T, T, n);
  for (int i = 0; i < n * n; ++i) T[i] += b[7] * A6[i] + b[5] * A4[i] + b[3] * A2[i];
  for (int i = 0; i < n; ++i) T[i * n + i] += b[1];
  matmul(A, T, U, n);
  for (int i = 0; i < n * n; ++i) T[i] = b[12] * A6[i] + b[10] * A4[i] + b[8] * A2[i];
  matmul(A6, T, V, n);
  for (int i = 0; i < n * n; ++i) V[i] += b[6] * A6[i] + b[4] * A4[i] + b[2] * A2[i];
  for (int i = 0; i < n; ++i) V[i * n + i] += b[0];
  double P[n * n], Q[n * n];
  for (int i = 0; i < n * n; ++i) P[i] = V[i] + U[i], Q[i] = V[i] - U[i];
  lu_solve(Q, P, n, n); /* P = Q^{-1} P */
  for (int k = 0; k < sq; ++k) matmul(P, P, P, n);
  memcpy(E, P, sizeof P);
}

/* the current-estimator gain L_d(h) (esorl._core.discrete_observer.discrete_gain) */
static void discrete_gain(double h, double *Ld) {
  enum { m = ESORL_M };
  if (!(h > 0)) {
    for (int i = 0; i < m; ++i) Ld[i] = 0.0;
    return;
  }
  double E[m * m], W[m * m];
  for (int i = 0; i < m * m; ++i) E[i] = 0.0;
  for (int i = 0; i < m - 1; ++i) E[i * m + i + 1] = 1.0;
  for (int i = 0; i < m; ++i) E[i * m] = -K_LGAIN[i];
  for (int i = 0; i < m * m; ++i) E[i] *= h / K_EPS;
  expm(E, W);
  for (int i = 0; i < m; ++i) W[i * m + i] -= 1.0;
  /* Faddeev-LeVerrier: c_0..c_m of det(sI - W) */
  double c[m + 1], Mk[m * m], T[m * m];
  for (int i = 0; i <= m; ++i) c[i] = 0.0;
  c[m] = 1.0;
  for (int i = 0; i < m * m; ++i) Mk[i] = 0.0;
  for (int k = 1; k <= m; ++k) {
    matmul(W, Mk, Mk, m);
    for (int i = 0; i < m; ++i) Mk[i * m + i] += c[m - k + 1];
    matmul(W, Mk, T, m);
    double tr = 0.0;
    for (int i = 0; i < m; ++i) tr += T[i * m + i];
    c[m - k] = -tr / k;
  }
  double acc[m], Dv[m], tmp[m];
  for (int i = 0; i < m; ++i) acc[i] = 0.0, Dv[i] = K_ACK_V[i];
  for (int j = 0; j <= m; ++j) {
    for (int i = 0; i < m; ++i) acc[i] += c[j] * Dv[i];
    for (int i = 0; i < m; ++i) tmp[i] = dot(K_ACK_D + i * m, Dv, m);
    memcpy(Dv, tmp, sizeof tmp);
  }
  for (int i = 0; i < m; ++i) Ld[i] = acc[i] / pow(h, (double)i);
}

static double factorial(int k) {
  double f = 1.0;
  for (int i = 2; i <= k; ++i) f *= i;
  return f;
}

/* x^- = Phi(h) x + Gamma(h) (f0 + g0 u), then x = x^- + L_d(hg) (y - x^-_1) */
static void discrete_update(esorl_ctrl_t *c, double *xh, double y, double up, double h,
                            double dt) {
  enum { m = ESORL_M };
  double xp[m];
  double f = f0(xh), g = g0(xh);
  for (int i = 0; i < m; ++i) {
    double s = 0.0;
    for (int j = i; j < m; ++j) s += pow(h, (double)(j - i)) / factorial(j - i) * xh[j];
    double gam = i <= m - 2 ? pow(h, (double)(m - 1 - i)) / factorial(m - 1 - i) : 0.0;
    xp[i] = s + gam * (f + g * up);
  }
  double hg = h > 0 ? h : dt;
  if (hg != c->ld_h) {
    discrete_gain(hg, c->ld);
    c->ld_h = hg;
  }
  double e = y - xp[0];
  for (int i = 0; i < m; ++i) xh[i] = xp[i] + c->ld[i] * e;
}
#endif

/* ---------------------------------------------------------------- one sample */
static double control(const double *s) {
  double xb[ESORL_M], J[ESORL_L * ESORL_N], bt[ESORL_L];
  eso_output(s + IX_XHAT, xb);
  esorl_phi_x(xb, J);
  for (int i = 0; i < ESORL_L; ++i) bt[i] = J[i * ESORL_N + ESORL_N - 1];
  double gx = g0(xb);
  double pol = -0.5 / K_R * gx * dot(bt, s + IX_TC, ESORL_L);
  return pol - xb[ESORL_M - 1] / gx;
}

static double actuator(double u_cmd, double u_prev, double dt) {
  double u = u_cmd;
  if (!isinf(K_DU_MAX)) {
    double du = K_DU_MAX * dt, d = u_cmd - u_prev;
    d = d < -du ? -du : (d > du ? du : d);
    u = u_prev + d;
  }
  if (!isinf(K_U_MAX)) u = u < -K_U_MAX ? -K_U_MAX : (u > K_U_MAX ? K_U_MAX : u);
  return u;
}

static int substeps_for(double dt) {
  if (K_SUBSTEPS > 0) return K_SUBSTEPS;
  double k = ceil(5.0 * dt / K_EPS);
  return k > 4 ? (int)k : 4;
}

typedef struct {
  double s[ESORL_NS];
  int active;
  double u, t_gamma, h_prev;
} sample_state;

/* One sample from st (esorl._loops.sampled.step): u_last NAN = st->u; u_hold NAN = none. */
static double sample(esorl_ctrl_t *c, sample_state *st, double y, double t, double dt,
                     double u_last, double u_hold) {
  double up = u_last != u_last ? st->u : u_last;
  int hold = 0;
#if ESORL_DISCRETE
  discrete_update(c, st->s + IX_XHAT, y, up, st->h_prev, dt);
  hold = 1;
#endif
  double u_cmd = control(st->s);
  double u = actuator(u_cmd, up, dt);
  if (u_hold == u_hold) u = u_hold;
  c->u_cmd = u_cmd;
  st->u = u;
  int k = substeps_for(dt);
  double h = dt / k;
#if ESORL_DISCRETE && ESORL_FROZEN
  k = 0; /* nothing moves within the sample */
#endif
  for (int i = 0; i < k; ++i)
    switched_rk4(c, st->s, &st->active, &st->t_gamma, y, u, h, t + i * h, hold);
#if ESORL_DISCRETE
  st->h_prev = dt;
#endif
  return u;
}

static int all_finite(const sample_state *st) {
  for (int i = 0; i < ESORL_NS; ++i)
    if (!isfinite(st->s[i])) return 0;
  return isfinite(st->u);
}

static void load_state(const esorl_ctrl_t *c, sample_state *st) {
  memcpy(st->s, c->s, sizeof st->s);
  st->active = c->active;
  st->u = c->u;
  st->t_gamma = c->t_gamma;
  st->h_prev = c->h_prev;
}

static void store_state(esorl_ctrl_t *c, const sample_state *st) {
  memcpy(c->s, st->s, sizeof st->s);
  c->active = st->active;
  c->u = st->u;
  c->t_gamma = st->t_gamma;
  c->h_prev = st->h_prev;
}

/* ---------------------------------------------------------------- entry points */
void esorl_ctrl_init(esorl_ctrl_t *c) {
  memset(c, 0, sizeof *c);
  grid_init(c);
  memcpy(c->s, K_STATE0, sizeof c->s);
  c->active = K_ACTIVE0;
  c->t_gamma = INFINITY;
  c->ld_h = -1.0;
  c->u_cmd = NAN;
}

size_t esorl_ctrl_sizeof(void) { return sizeof(esorl_ctrl_t); }

double esorl_ctrl_step(esorl_ctrl_t *c, double y, double dt, double u_applied) {
  c->status = ESORL_OK;
  if (!isfinite(y)) {
    c->status = ESORL_BAD_Y;
    return c->u;
  }
  if (!(dt > 0.0) || !(dt <= K_DT_MAX)) {
    c->status = ESORL_BAD_DT;
    return c->u;
  }
  if (isinf(u_applied)) {
    c->status = ESORL_BAD_U_APPLIED;
    return c->u;
  }
  sample_state st;
  double ua = u_applied; /* NAN: the u this controller returned */
  double ucmd_keep = c->u_cmd, ldh_keep = c->ld_h, ld_keep[ESORL_M];
  memcpy(ld_keep, c->ld, sizeof ld_keep);
  if (ua == ua && !ESORL_DISCRETE && c->has_prev) {
    /* held scheme: redo the previous sample with the input really applied */
    sample_state ps;
    memcpy(ps.s, c->prev_s, sizeof ps.s);
    ps.active = c->prev_active;
    ps.u = c->prev_u;
    ps.t_gamma = c->prev_t_gamma;
    ps.h_prev = c->prev_h_prev;
    sample(c, &ps, c->prev_y, c->prev_t, c->prev_dt, NAN, ua);
    if (!all_finite(&ps)) {
      c->status = ESORL_BAD_U_APPLIED;
      c->u_cmd = ucmd_keep;
      return c->u;
    }
    st = ps;
  } else {
    load_state(c, &st);
  }
  sample_state before = st;
  double u = sample(c, &st, y, c->t, dt, ua, NAN);
  if (!all_finite(&st)) {
    c->status = ESORL_NONFINITE;
    c->u_cmd = ucmd_keep;
    c->ld_h = ldh_keep;
    memcpy(c->ld, ld_keep, sizeof ld_keep);
    return c->u;
  }
  memcpy(c->prev_s, before.s, sizeof before.s);
  c->prev_active = before.active;
  c->prev_u = before.u;
  c->prev_t_gamma = before.t_gamma;
  c->prev_h_prev = before.h_prev;
  c->prev_y = y;
  c->prev_t = c->t;
  c->prev_dt = dt;
  c->has_prev = 1;
  store_state(c, &st);
  c->t = c->t + dt;
  return u;
}

int esorl_ctrl_status(const esorl_ctrl_t *c) { return c->status; }

void esorl_ctrl_get_state(const esorl_ctrl_t *c, double *out) {
  memcpy(out, c->s, sizeof c->s);
  out[ESORL_NS + 0] = c->active;
  out[ESORL_NS + 1] = c->u;
  out[ESORL_NS + 2] = c->t_gamma;
  out[ESORL_NS + 3] = c->h_prev;
  out[ESORL_NS + 4] = c->t;
}

void esorl_ctrl_set_state(esorl_ctrl_t *c, const double *in) {
  memcpy(c->s, in, sizeof c->s);
  c->active = in[ESORL_NS + 0] != 0.0;
  c->u = in[ESORL_NS + 1];
  c->t_gamma = in[ESORL_NS + 2];
  c->h_prev = in[ESORL_NS + 3];
  c->t = in[ESORL_NS + 4];
  c->has_prev = 0;
  c->status = ESORL_OK;
}

int esorl_ctrl_nstate(void) { return ESORL_NS; }
size_t esorl_ctrl_offset_t(void) { return offsetof(esorl_ctrl_t, t); }
size_t esorl_ctrl_offset_s(void) { return offsetof(esorl_ctrl_t, s); }
