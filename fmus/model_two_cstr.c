/*
 * Two propylene-glycol CSTRs in series (docs/models.md section 2). Same kinetics and physical
 * properties as the single PG CSTR. Time in minutes (rates per hour divided by 60).
 *
 *   q1 = q0 + qw1, q2 = q1 + qw2
 *   dC1/dt = [(F_PO - C1 q1)/V1 - k(T1) C1^2] / 60
 *   dT1/dt = [k(T1) C1^2 (-dH) V1 - q1 (T1 - T0) cP] / (V1 cP) / 60
 *   dC2/dt = [(C1 q1 - C2 q2)/V2 - k(T2) C2^2] / 60
 *   dT2/dt = [k(T2) C2^2 (-dH) V2 - q1 (T2 - T1) cP - qw2 (T2 - T0) cP] / (V2 cP) / 60
 *   q1_out = q1 / 60, q2_out = q2 / 60   (outflows, m3/min)
 *
 * Directional derivatives: analytic (hand-written forward mode with respect to the states, the
 * inputs and all parameters V1, V2, k0, E, R, dH, q0, cP).
 */
#include <math.h>

#include "fmu_core.h"

#define VAL(name) (m->r[VR_##name])
#define SEED(name) (seed ? seed[VR_##name] : 0.0)

/* Arrhenius rate constant and its tangent */
static void arrhenius(double T, double dT, double k0, double dk0, double E, double dE, double Rg, double dRg,
                      double *k, double *dk) {
    const double Tk = T + 273.2;
    const double e = exp(-E / (Rg * Tk));
    *k = k0 * e;
    *dk = e * dk0 + *k * (-dE / (Rg * Tk) + E * dRg / (Rg * Rg * Tk) + E * dT / (Rg * Tk * Tk));
}

Status model_eval(Instance *m, const double *seed, double *tg) {
    const double qw1 = VAL(qw1), qw2 = VAL(qw2), F = VAL(F_PO), T0 = VAL(T0), V1 = VAL(V1), V2 = VAL(V2);
    const double k0 = VAL(k0), E = VAL(E), Rg = VAL(R), mdH = -VAL(dH), q0 = VAL(q0), cP = VAL(cP);
    const double C1 = VAL(C1), T1 = VAL(T1), C2 = VAL(C2), T2 = VAL(T2);
    const double q1 = q0 + qw1, q2 = q1 + qw2;
    const double dk0 = SEED(k0), dE = SEED(E), dRg = SEED(R);
    const double dT1 = SEED(T1), dT2 = SEED(T2);
    double k1, dk1, k2, dk2;
    arrhenius(T1, dT1, k0, dk0, E, dE, Rg, dRg, &k1, &dk1);
    arrhenius(T2, dT2, k0, dk0, E, dE, Rg, dRg, &k2, &dk2);
    {
        const double r1 = k1 * C1 * C1, r2 = k2 * C2 * C2;
        const double G = q1 * (T2 - T1) + qw2 * (T2 - T0);

        VAL(der_C1) = ((F - C1 * q1) / V1 - r1) / 60.0;
        VAL(der_T1) = (r1 * mdH / cP - q1 * (T1 - T0) / V1) / 60.0;
        VAL(der_C2) = ((C1 * q1 - C2 * q2) / V2 - r2) / 60.0;
        VAL(der_T2) = (r2 * mdH / cP - G / V2) / 60.0;
        VAL(T1_out) = T1;
        VAL(T2_out) = T2;
        VAL(C2_out) = C2;
        VAL(conversion) = 1.0 - C2 * q2 / F;
        VAL(q1_out) = q1 / 60.0;
        VAL(q2_out) = q2 / 60.0;

        if (seed != NULL) {
            const double dqw1 = SEED(qw1), dqw2 = SEED(qw2), dF = SEED(F_PO), dT0 = SEED(T0);
            const double dV1 = SEED(V1), dV2 = SEED(V2), dmdH = -SEED(dH), dcP = SEED(cP);
            const double dC1 = SEED(C1), dC2 = SEED(C2);
            const double dq1 = SEED(q0) + dqw1, dq2 = dq1 + dqw2;
            const double dr1 = dk1 * C1 * C1 + 2.0 * k1 * C1 * dC1;
            const double dr2 = dk2 * C2 * C2 + 2.0 * k2 * C2 * dC2;
            const double dG = dq1 * (T2 - T1) + q1 * (dT2 - dT1) + dqw2 * (T2 - T0) + qw2 * (dT2 - dT0);
            const double dheat1 = dr1 * mdH / cP + r1 * dmdH / cP - r1 * mdH * dcP / (cP * cP);
            const double dheat2 = dr2 * mdH / cP + r2 * dmdH / cP - r2 * mdH * dcP / (cP * cP);
            tg[VR_der_C1] = ((dF - dC1 * q1 - C1 * dq1) / V1 - (F - C1 * q1) * dV1 / (V1 * V1) - dr1) / 60.0;
            tg[VR_der_T1] = (dheat1 - (dq1 * (T1 - T0) + q1 * (dT1 - dT0)) / V1
                             + q1 * (T1 - T0) * dV1 / (V1 * V1)) / 60.0;
            tg[VR_der_C2] = ((dC1 * q1 + C1 * dq1 - dC2 * q2 - C2 * dq2) / V2
                             - (C1 * q1 - C2 * q2) * dV2 / (V2 * V2) - dr2) / 60.0;
            tg[VR_der_T2] = (dheat2 - dG / V2 + G * dV2 / (V2 * V2)) / 60.0;
            tg[VR_T1_out] = dT1;
            tg[VR_T2_out] = dT2;
            tg[VR_C2_out] = dC2;
            tg[VR_conversion] = -(dC2 * q2 + C2 * dq2) / F + C2 * q2 * dF / (F * F);
            tg[VR_q1_out] = dq1 / 60.0;
            tg[VR_q2_out] = dq2 / 60.0;
        }
    }
    return ST_OK;
}
