/*
 * Binary distillation column, LV configuration (docs/models.md section 3): constant relative
 * volatility, constant molar overflow, saturated-liquid feed, total condenser, partial reboiler,
 * N_TRAYS trays numbered from the bottom, feed on tray NF_TRAY, Francis-weir tray hydraulics.
 * Condenser and reboiler holdups constant (perfect level control: D = V - L, B = L_1 - V).
 * Time in minutes, flows in kmol/min.
 * Directional derivatives: analytic (hand-written forward mode of the equations below, with
 * respect to states, inputs and parameters; d h_ow^1.5 / d M is taken as 0 on a dry weir).
 */
#include <math.h>

#include "fmu_core.h"

#define PI 3.14159265358979323846
#define NT N_TRAYS

#define R(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

static void vle(double x, double a, double dx, double da, double *y, double *dy) {
    const double den = 1.0 + (a - 1.0) * x;
    *y = a * x / den;
    *dy = ((da * x + a * dx) * den - a * x * (da * x + (a - 1.0) * dx)) / (den * den);
}

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double Lr = R(L), Vb = R(V), F = R(F), zF = R(zF);
    const double a = R(alpha), rho = R(rho), Dc = R(D_c), lw = R(l_w), hw = R(h_w), MD = R(M_D), MB = R(M_B);
    const double xB = R(xB), xD = R(xD);
    const double *x = &m->r[VR_x], *M = &m->r[VR_M];
    const double Ac = PI * Dc * Dc / 4.0;
    const int has_seed = seed != NULL;
    const double dLr = SEED(L), dVb = SEED(V), dF = SEED(F), dzF = SEED(zF);
    const double da = SEED(alpha), drho = SEED(rho), dDc = SEED(D_c), dlw = SEED(l_w), dhw = SEED(h_w);
    const double dMD = SEED(M_D), dMB = SEED(M_B), dxB = SEED(xB), dxD = SEED(xD);
    const double dAc = PI * Dc * dDc / 2.0;
    double Lt[NT + 2], dLt[NT + 2], xt[NT + 2], dxt[NT + 2], y[NT + 1], dy[NT + 1];
    double L1, dL1, Bf, dBf;
    int i;

    /* liquid leaving tray i (Francis weir), i = 1..N; L_{N+1} = reflux, x_{N+1} = xD */
    for (i = 1; i <= NT; i++) {
        const double Mi = M[i - 1];
        const double dMi = has_seed ? seed[VR_M + i - 1] : 0.0;
        const double how = Mi / (rho * Ac) - hw;
        xt[i] = x[i - 1];
        dxt[i] = has_seed ? seed[VR_x + i - 1] : 0.0;
        if (how > 0.0) {
            const double s = sqrt(how);
            const double dhow = dMi / (rho * Ac) - Mi * drho / (rho * rho * Ac) - Mi * dAc / (rho * Ac * Ac) - dhw;
            Lt[i] = rho * 111.0 * lw * how * s;
            dLt[i] = 111.0 * (drho * lw * how * s + rho * dlw * how * s + rho * lw * 1.5 * s * dhow);
        } else {
            Lt[i] = 0.0;
            dLt[i] = 0.0;
        }
    }
    Lt[NT + 1] = Lr;
    dLt[NT + 1] = dLr;
    xt[NT + 1] = xD;
    dxt[NT + 1] = dxD;
    /* vapour compositions: y[0] from the reboiler, y[i] from tray i */
    vle(xB, a, dxB, da, &y[0], &dy[0]);
    for (i = 1; i <= NT; i++) vle(xt[i], a, dxt[i], da, &y[i], &dy[i]);

    for (i = 1; i <= NT; i++) {
        const int feed = (i == NF_TRAY);
        const double Mi = M[i - 1];
        const double dMdt = Lt[i + 1] - Lt[i] + (feed ? F : 0.0);
        const double comp = Lt[i + 1] * xt[i + 1] + Vb * y[i - 1] - Lt[i] * xt[i] - Vb * y[i] + (feed ? F * zF : 0.0);
        const double dxdt = (comp - xt[i] * dMdt) / Mi;
        m->r[VR_der_M + i - 1] = dMdt;
        m->r[VR_der_x + i - 1] = dxdt;
        m->r[VR_Mvol + i - 1] = Mi / rho;
        m->r[VR_Lvol + i - 1] = Lt[i] / rho;
        if (has_seed) {
            const double dMi = seed[VR_M + i - 1];
            const double ddM = dLt[i + 1] - dLt[i] + (feed ? dF : 0.0);
            const double dcomp = dLt[i + 1] * xt[i + 1] + Lt[i + 1] * dxt[i + 1] + dVb * y[i - 1] + Vb * dy[i - 1]
                                 - dLt[i] * xt[i] - Lt[i] * dxt[i] - dVb * y[i] - Vb * dy[i]
                                 + (feed ? dF * zF + F * dzF : 0.0);
            tg[VR_der_M + i - 1] = ddM;
            tg[VR_der_x + i - 1] = (dcomp - dxt[i] * dMdt - xt[i] * ddM) / Mi - dxdt * dMi / Mi;
            tg[VR_Mvol + i - 1] = dMi / rho - Mi * drho / (rho * rho);
            tg[VR_Lvol + i - 1] = dLt[i] / rho - Lt[i] * drho / (rho * rho);
        }
    }
    L1 = Lt[1];
    dL1 = dLt[1];
    Bf = L1 - Vb;
    dBf = dL1 - dVb;
    R(der_xD) = Vb * (y[NT] - xD) / MD;
    R(der_xB) = (L1 * xt[1] - Vb * y[0] - Bf * xB) / MB;
    R(xD_out) = xD;
    R(xB_out) = xB;
    R(D) = Vb - Lr;
    R(B) = Bf;
    if (has_seed) {
        const double fD = m->r[VR_der_xD], fB = m->r[VR_der_xB];
        tg[VR_der_xD] = (dVb * (y[NT] - xD) + Vb * (dy[NT] - dxD)) / MD - fD * dMD / MD;
        tg[VR_der_xB] = (dL1 * xt[1] + L1 * dxt[1] - dVb * y[0] - Vb * dy[0] - dBf * xB - Bf * dxB) / MB - fB * dMB / MB;
        tg[VR_xD_out] = dxD;
        tg[VR_xB_out] = dxB;
        tg[VR_D] = dVb - dLr;
        tg[VR_B] = dBf;
    }
    return ST_OK;
}
