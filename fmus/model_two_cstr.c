/*
 * Two propylene-glycol CSTRs in series (docs/models.md section 2). Same kinetics and physical
 * properties as the single PG CSTR. Time in minutes (rates per hour divided by 60).
 * Directional derivatives: analytic (hand-written forward mode of the equations below).
 */
#include <math.h>

#include "fmu_core.h"

#define K0 3.294e26   /* m3/(kmol h) */
#define EA 155600.0   /* kJ/kmol */
#define RG 8.314      /* kJ/(kmol K) */
#define DH (-90000.0) /* kJ/kmol */
#define Q0 2.556      /* m3/h */
#define CP 3558.0     /* kJ/(m3 K) */

#define R(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double qw1 = R(qw1), qw2 = R(qw2), F = R(F_PO), T0 = R(T0), V1 = R(V1), V2 = R(V2);
    const double C1 = R(C1), T1 = R(T1), C2 = R(C2), T2 = R(T2);
    const double q1 = Q0 + qw1, q2 = q1 + qw2;
    const double Tk1 = T1 + 273.2, Tk2 = T2 + 273.2;
    const double k1 = K0 * exp(-EA / (RG * Tk1)), k2 = K0 * exp(-EA / (RG * Tk2));
    const double r1 = k1 * C1 * C1, r2 = k2 * C2 * C2;
    const double G = q1 * (T2 - T1) + qw2 * (T2 - T0);

    R(der_C1) = ((F - C1 * q1) / V1 - r1) / 60.0;
    R(der_T1) = (r1 * (-DH) / CP - q1 * (T1 - T0) / V1) / 60.0;
    R(der_C2) = ((C1 * q1 - C2 * q2) / V2 - r2) / 60.0;
    R(der_T2) = (r2 * (-DH) / CP - G / V2) / 60.0;
    R(T1_out) = T1;
    R(T2_out) = T2;
    R(C2_out) = C2;
    R(conversion) = 1.0 - C2 * q2 / F;

    if (seed != NULL) {
        const double dqw1 = SEED(qw1), dqw2 = SEED(qw2), dF = SEED(F_PO), dT0 = SEED(T0);
        const double dV1 = SEED(V1), dV2 = SEED(V2);
        const double dC1 = SEED(C1), dT1 = SEED(T1), dC2 = SEED(C2), dT2 = SEED(T2);
        const double dq1 = dqw1, dq2 = dqw1 + dqw2;
        const double dk1 = k1 * EA / (RG * Tk1 * Tk1) * dT1, dk2 = k2 * EA / (RG * Tk2 * Tk2) * dT2;
        const double dr1 = dk1 * C1 * C1 + 2.0 * k1 * C1 * dC1;
        const double dr2 = dk2 * C2 * C2 + 2.0 * k2 * C2 * dC2;
        const double dG = dq1 * (T2 - T1) + q1 * (dT2 - dT1) + dqw2 * (T2 - T0) + qw2 * (dT2 - dT0);
        tg[VR_der_C1] = ((dF - dC1 * q1 - C1 * dq1) / V1 - (F - C1 * q1) * dV1 / (V1 * V1) - dr1) / 60.0;
        tg[VR_der_T1] = (dr1 * (-DH) / CP - (dq1 * (T1 - T0) + q1 * (dT1 - dT0)) / V1
                         + q1 * (T1 - T0) * dV1 / (V1 * V1)) / 60.0;
        tg[VR_der_C2] = ((dC1 * q1 + C1 * dq1 - dC2 * q2 - C2 * dq2) / V2
                         - (C1 * q1 - C2 * q2) * dV2 / (V2 * V2) - dr2) / 60.0;
        tg[VR_der_T2] = (dr2 * (-DH) / CP - dG / V2 + G * dV2 / (V2 * V2)) / 60.0;
        tg[VR_T1_out] = dT1;
        tg[VR_T2_out] = dT2;
        tg[VR_C2_out] = dC2;
        tg[VR_conversion] = -(dC2 * q2 + C2 * dq2) / F + C2 * q2 * dF / (F * F);
    }
    return ST_OK;
}
