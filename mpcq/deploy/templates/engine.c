//@ engine.c: the search of the generated mpcq_solver.c (mpcq codegen), copied after the text of
//@ mpcq_solver.c.in. Nothing is filled in: these //@ notes are dropped, and the lines between
//@ //@if XREF and //@endif (mpcq_solve, the paper's call) are kept only for scenarios with a
//@ system to emulate (MPCQ_HAS_XREF 1), and those between //@if MOVING and //@endif (the model of
//@ each solve, mpcq_solve_moving) only for `mpcq codegen --time-varying`. The model is read through
//@ AD_(j), WA_(j), DIR_(j), SR_, TR_, KR_, LR_ and DSD_: the baked tables, or with MPCQ_MOVING the
//@ solve's own, stage by stage. //@if OBSERVER keeps mpcq_correct and mpcq_predict (--observer).
//@ It uses the macros and tables of mpcq_solver.c.in, so it
//@ is compiled as part of the generated mpcq_solver.c (tests/test_codegen.py, with STRICT_FLAGS);
//@ as it stands it is valid C after that top, e.g. with TOP the text of a generated
//@ mpcq_solver.c (paper scenario) before "/* The search state" and DIR its folder:
//@   cc -std=c99 -pedantic -fsyntax-only -I DIR -include TOP engine.c
#if MPCQ_MOVING
/* The model of one solve, stage by stage (fill_model): A_j, w_j, the LQ cost-to-go S_j, T_j, K_j,
 * L_j of its stages, each label's move B_j u and d'S_{j+1}d. */
typedef struct {
    double ad[NH][NX][NX];
    double wa[NH][NX];
    double sr[NH + 1][NX][NX];
    double tr[NH][NX][NX];
    double kr[NH][NX][NX];
    double lr[NH][NX][NX];
    double dir[NH][NL][NX];
    double dsd[NH][NL];
} mpcq_model;
#define AD_(j) (w->model.ad[j])
#define WA_(j) (w->model.wa[j])
#define DIR_(j) (w->model.dir[j])
#define SR_ (w->model.sr)
#define TR_ (w->model.tr)
#define KR_ (w->model.kr)
#define LR_ (w->model.lr)
#define DSD_ (w->model.dsd)
#else
#define AD_(j) AD
#define WA_(j) WA
#define DIR_(j) DIR
#define SR_ SR
#define TR_ TR
#define KR_ KR
#define LR_ LR
#define DSD_ DSD
#endif

/* The search state: one node per depth (depth-first, iterative). */
typedef struct {
#if MPCQ_MOVING
    mpcq_model model;
#endif
    const mpcq_table *tab[NH];
    double ref[NH + 1][NY];
    double sv[NH + 1][NX]; /* V_j(x) = x'S_j x + 2 sv_j'x + sc_j, the admissible tail bound */
    double sc[NH + 1];
    double xs[NH + 1][NX];
    double acc[NH + 1];
    double base[NH];
    double vals[NH][NL]; /* the kept children of each depth: bound and position (order) */
    int order[NH][NL];
    int kept[NH];
    int nxt[NH];
    int seq[NH];
    int best[NH];
    int prev;
    int pass;
    int found;
    int depth;
    long nodes;
    double limit;    /* pass 0: the incumbent's cost; pass 1: J* + tolerance */
    double best_cost;
    double min_cut;  /* pass 0: least value of anything cut or displaced */
} mpcq_work;

/* The label set of one step under a channel mask, as Scenario.alphabet(mask) builds it: each
 * direction with an available pattern, with its cheapest available one (ties within 1e-12
 * relative: the smallest pattern index). */
static void build_table(const unsigned char *row, mpcq_table *t)
{
    unsigned long avail = 0ul;
    int i, k, r, cnt = 0;
    for (i = 0; i < NU; i++) {
        if (row[i]) {
            avail |= 1ul << i;
        }
    }
    for (k = 0; k < NL; k++) {
        double lowest = 0.0;
        int any = 0;
        for (r = LSTART[k]; r < LSTART[k + 1]; r++) {
            int q = LPAT[r];
            if ((PSUP[q] & ~avail) == 0ul && (!any || PCOST[q] < lowest)) {
                lowest = PCOST[q];
                any = 1;
            }
        }
        if (!any) {
            continue;
        }
        for (r = LSTART[k]; r < LSTART[k + 1]; r++) {
            int q = LPAT[r];
            if ((PSUP[q] & ~avail) == 0ul && PCOST[q] <= lowest + 1e-12 * (1.0 + fabs(lowest))) {
                t->lab[cnt] = k;
                t->pat[cnt] = q;
                t->dcost[cnt] = PCOST[q];
                cnt++;
                break;
            }
        }
    }
    t->cnt = cnt;
}

static int all_available(const unsigned char *row)
{
    int i;
    for (i = 0; i < NU; i++) {
        if (!row[i]) {
            return 0;
        }
    }
    return 1;
}

/* The affine part (sv, sc) of the tail bound for this solve's reference and w. */
static void prepare(mpcq_work *w)
{
    double pr[NY], t[NX], inner[NX], qr[NY];
    double acc, quad, row, cprime, gtg, gt, rqr, cn;
    int a, b, j;
    for (a = 0; a < NY; a++) {
        pr[a] = 0.0;
        for (b = 0; b < NY; b++) {
            pr[a] += PW[a][b] * w->ref[NH][b];
        }
    }
    for (a = 0; a < NX; a++) {
        acc = 0.0;
        for (b = 0; b < NY; b++) {
            acc -= CM[b][a] * pr[b];
        }
        w->sv[NH][a] = acc;
    }
    cn = 0.0;
    for (a = 0; a < NY; a++) {
        cn += w->ref[NH][a] * pr[a];
    }
    w->sc[NH] = cn;
    for (j = NH - 1; j >= 0; j--) {
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += KR_[j][a][b] * w->sv[j + 1][b];
            }
            t[a] = acc;
        }
        quad = 0.0;
        for (a = 0; a < NX; a++) {
            row = 0.0;
            for (b = 0; b < NX; b++) {
                row += LR_[j][a][b] * w->sv[j + 1][b];
            }
            quad += w->sv[j + 1][a] * row;
        }
        cprime = w->sc[j + 1] - quad;
        gtg = 0.0;
        gt = 0.0;
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += TR_[j][a][b] * WA_(j)[b];
            }
            inner[a] = acc + t[a];
            gtg += WA_(j)[a] * acc;
            gt += WA_(j)[a] * t[a];
        }
        for (a = 0; a < NY; a++) {
            acc = 0.0;
            for (b = 0; b < NY; b++) {
                acc += QW[a][b] * w->ref[j][b];
            }
            qr[a] = acc;
        }
        rqr = 0.0;
        for (a = 0; a < NY; a++) {
            rqr += w->ref[j][a] * qr[a];
        }
        for (a = 0; a < NX; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += AD_(j)[b][a] * inner[b];
            }
            for (b = 0; b < NY; b++) {
                acc -= CM[b][a] * qr[b];
            }
            w->sv[j][a] = acc;
        }
        w->sc[j] = rqr + gtg + 2.0 * gt + cprime;
    }
}

/* Bound the children of the node at depth d, in label order, dropping those that cannot beat the
 * incumbent (pass 0) or the limit (pass 1). Pass 0 visits them in bound order by selecting the
 * least remaining one at each visit (few are visited before a cut, so this beats sorting). */
static void expand(mpcq_work *w, int d)
{
    const mpcq_table *t = w->tab[d];
    double e[NY], y[NX], sy[NX];
    double st = 0.0, base, vy, acc, row, lin, stage, bound, limit, min_cut;
    double *vals;
    int *order;
    int a, b, k, pass, leaves, kept = 0;
#if SWITCHING
    int from = d == 0 ? w->prev : w->tab[d - 1]->lab[w->seq[d - 1]];
#endif
    for (a = 0; a < NY; a++) {
        acc = -w->ref[d][a];
        for (b = 0; b < NX; b++) {
            acc += CM[a][b] * w->xs[d][b];
        }
        e[a] = acc;
    }
    for (a = 0; a < NY; a++) {
        row = 0.0;
        for (b = 0; b < NY; b++) {
            row += QW[a][b] * e[b];
        }
        st += e[a] * row;
    }
    base = w->acc[d] + st;
    for (a = 0; a < NX; a++) {
        acc = WA_(d)[a];
        for (b = 0; b < NX; b++) {
            acc += AD_(d)[a][b] * w->xs[d][b];
        }
        y[a] = acc;
    }
    vy = w->sc[d + 1];
    for (a = 0; a < NX; a++) {
        row = 0.0;
        for (b = 0; b < NX; b++) {
            row += SR_[d + 1][a][b] * y[b];
        }
        sy[a] = row + w->sv[d + 1][a];
        vy += y[a] * (row + 2.0 * w->sv[d + 1][a]);
    }
    /* locals, so that the stores below (which could alias them) do not force reloads */
    limit = w->limit;
    min_cut = w->min_cut;
    pass = w->pass;
    leaves = pass == 0 && d == NH - 1;
    vals = w->vals[d];
    order = w->order[d];
    for (k = 0; k < t->cnt; k++) {
        int lab = t->lab[k];
        stage = t->dcost[k];
#if SWITCHING
        stage += TRANS[from][lab];
        if (!(stage < INFINITY)) {
            continue;
        }
#endif
        lin = 0.0;
        for (a = 0; a < NX; a++) {
            lin += DIR_(d)[lab][a] * sy[a];
        }
        bound = base + stage + vy + 2.0 * lin + DSD_[d][lab];
        if (pass == 0) {
            if (bound >= limit) {
                if (bound < min_cut) {
                    min_cut = bound;
                }
                continue;
            }
        } else if (bound > limit) {
            continue;
        }
        if (leaves) {
            /* pass 0 at the last step: only the least leaf can become the incumbent, every other
             * one would be cut right after it (so it is recorded as cut now) */
            if (kept == 0 || bound < vals[0]) {
                if (kept && vals[0] < min_cut) {
                    min_cut = vals[0];
                }
                vals[0] = bound;
                order[0] = k;
                kept = 1;
            } else if (bound < min_cut) {
                min_cut = bound;
            }
            continue;
        }
        vals[kept] = bound;
        order[kept] = k;
        kept++;
    }
    w->min_cut = min_cut;
    w->nxt[d] = 0;
    w->kept[d] = kept;
    w->base[d] = base;
}

/* Depth-first search, both passes; returns 1 when it ended, 0 when the node budget stopped it. */
static int search(mpcq_work *w)
{
    int d, k, a, b, j;
    double bound, stage, acc;
    for (;;) {
        d = w->depth;
        if (d < 0) {
            if (w->pass == 0 && w->found) {
                double limit = w->best_cost + 1e-9 * (1.0 + fabs(w->best_cost));
                if (!(w->min_cut <= limit)) {
                    return 1; /* nothing else within the tolerance: pass 1 would return the same */
                }
                w->pass = 1;
                w->limit = limit;
                w->depth = 0;
                expand(w, 0);
                continue;
            }
            return 1;
        }
        if (w->nxt[d] >= w->kept[d]) {
            w->depth = d - 1;
            continue;
        }
        if (w->pass == 0) { /* the least remaining bound (ties: the smaller label) to slot nxt */
            int r, slot = w->nxt[d], pick = slot, end = w->kept[d];
            int *order = w->order[d];
            double *vals = w->vals[d];
            double vp = vals[slot];
            int kp = order[slot];
            for (r = slot + 1; r < end; r++) {
                double v = vals[r];
                if (v < vp || (v == vp && order[r] < kp)) {
                    pick = r;
                    vp = v;
                    kp = order[r];
                }
            }
            vals[pick] = vals[slot];
            order[pick] = order[slot];
            vals[slot] = vp;
            order[slot] = kp;
        }
        k = w->order[d][w->nxt[d]];
        bound = w->vals[d][w->nxt[d]];
        w->nxt[d]++;
        if (w->pass == 0) {
            if (bound >= w->limit) { /* children are in bound order: the rest cannot do better */
                if (bound < w->min_cut) {
                    w->min_cut = bound;
                }
                w->depth = d - 1;
                continue;
            }
        } else if (bound > w->limit) {
            continue;
        }
#if MPCQ_NODE_BUDGET > 0
        if (w->found && w->nodes >= MPCQ_NODE_BUDGET) {
            return 0;
        }
#endif
        w->nodes++;
        w->seq[d] = k;
        if (d >= NH - 1) { /* a leaf: its bound is its cost (>=: lets the compiler see d + 1 < NH below) */
            for (j = 0; j < NH; j++) {
                w->best[j] = w->seq[j];
            }
            if (w->pass == 1) {
                w->best_cost = bound;
                return 1;
            }
            if (w->found && w->best_cost < w->min_cut) {
                w->min_cut = w->best_cost;
            }
            w->best_cost = bound;
            w->limit = bound;
            w->found = 1;
            continue;
        }
        stage = w->tab[d]->dcost[k];
#if SWITCHING
        stage += TRANS[d == 0 ? w->prev : w->tab[d - 1]->lab[w->seq[d - 1]]][w->tab[d]->lab[k]];
#endif
        w->acc[d + 1] = w->base[d] + stage;
        for (a = 0; a < NX; a++) {
            acc = WA_(d)[a] + DIR_(d)[w->tab[d]->lab[k]][a];
            for (b = 0; b < NX; b++) {
                acc += AD_(d)[a][b] * w->xs[d][b];
            }
            w->xs[d + 1][a] = acc;
        }
        expand(w, d + 1);
        w->depth = d + 1;
    }
}

//@if MOVING

/* A symmetric generalised inverse of the symmetric positive semidefinite A into out (A G A = A):
 * LDL' with diagonal pivoting, stopped once the largest pivot left is below 1e-12 of A's largest
 * diagonal, and the inverse of the pivoted block it factored (the compiled
 * mpcq.solvers.kernels.lq.symmetric_ginv, step for step). */
static void ginv_sym(double A[NU][NU], double out[NU][NU])
{
    double W[NU][NU], largest = 0.0, cut, pivot, tmp, acc, ya, yb;
    int perm[NU], rank = 0, a, b, c, i, k, p, t;
    for (a = 0; a < NU; a++) {
        perm[a] = a;
        if (A[a][a] > largest) {
            largest = A[a][a];
        }
        for (b = 0; b < NU; b++) {
            W[a][b] = A[a][b];
            out[a][b] = 0.0;
        }
    }
    cut = 1e-12 * largest;
    for (k = 0; k < NU; k++) {
        p = k;
        for (i = k + 1; i < NU; i++) {
            if (W[i][i] > W[p][p]) {
                p = i;
            }
        }
        if (!(W[p][p] > cut)) {
            break;
        }
        if (p != k) {
            t = perm[k];
            perm[k] = perm[p];
            perm[p] = t;
            for (c = 0; c < NU; c++) {
                tmp = W[k][c];
                W[k][c] = W[p][c];
                W[p][c] = tmp;
            }
            for (c = 0; c < NU; c++) {
                tmp = W[c][k];
                W[c][k] = W[c][p];
                W[c][p] = tmp;
            }
        }
        pivot = W[k][k];
        for (i = k + 1; i < NU; i++) {
            W[i][k] /= pivot;
        }
        for (i = k + 1; i < NU; i++) {
            for (c = k + 1; c <= i; c++) {
                W[i][c] -= W[i][k] * pivot * W[c][k];
                W[c][i] = W[i][c];
            }
        }
        rank = k + 1;
    }
    for (i = 0; i < rank; i++) { /* Y = L^-1, Y[i][c] kept at W[c][i] */
        for (c = 0; c < i; c++) {
            acc = -W[i][c];
            for (k = c + 1; k < i; k++) {
                acc -= W[i][k] * W[c][k];
            }
            W[c][i] = acc;
        }
    }
    for (a = 0; a < rank; a++) { /* G = P' (Y' D^-1 Y) P */
        for (b = 0; b <= a; b++) {
            acc = 0.0;
            for (k = a; k < rank; k++) {
                ya = k == a ? 1.0 : W[a][k];
                yb = k == b ? 1.0 : W[b][k];
                acc += ya * yb / W[k][k];
            }
            out[perm[a]][perm[b]] = acc;
            out[perm[b]][perm[a]] = acc;
        }
    }
}

/* B_j: the solve's (bd, N*n*m row-major) or the scenario's. */
static void stage_input(const double *bd, int j, double B[NX][NU])
{
    int a, i;
    for (a = 0; a < NX; a++) {
        for (i = 0; i < NU; i++) {
            B[a][i] = bd ? bd[(j * NX + a) * NU + i] : BD[a][i];
        }
    }
}

/* The model of one solve (ad N*n*n, bd N*n*m, wv N*n, each row-major per stage, or NULL for the
 * scenario's): its stages, the unconstrained LQ cost-to-go of their stage costs (the compiled
 * mpcq.solvers.kernels.lq.cost_to_go: S_N = C'PC, M = R + B'S B, L = B M- B', K = I - S L,
 * T = S - S L S, S_j = C'QC + A'T A), each label's move B_j u and d'S_{j+1}d. */
static void fill_model(mpcq_model *mv, const double *ad, const double *bd, const double *wv)
{
    double B[NX][NU], qx[NX][NX], px[NX][NX], SB[NX][NU], M[NU][NU], Mi[NU][NU], BMi[NX][NU];
    double SL[NX][NX], TA[NX][NX], acc, accp, mean, quad, row;
    int j, a, b, c, d, i, k;
    for (a = 0; a < NX; a++) {
        for (b = 0; b < NX; b++) {
            acc = 0.0;
            accp = 0.0;
            for (c = 0; c < NY; c++) {
                for (d = 0; d < NY; d++) {
                    acc += CM[c][a] * QW[c][d] * CM[d][b];
                    accp += CM[c][a] * PW[c][d] * CM[d][b];
                }
            }
            qx[a][b] = acc;
            px[a][b] = accp;
        }
    }
    for (j = 0; j < NH; j++) {
        for (a = 0; a < NX; a++) {
            for (b = 0; b < NX; b++) {
                mv->ad[j][a][b] = ad ? ad[(j * NX + a) * NX + b] : AD[a][b];
            }
            mv->wa[j][a] = wv ? wv[j * NX + a] : WA[a];
        }
    }
    for (a = 0; a < NX; a++) {
        for (b = 0; b < NX; b++) {
            mv->sr[NH][a][b] = 0.5 * (px[a][b] + px[b][a]);
        }
    }
    for (j = NH - 1; j >= 0; j--) {
        double (*A)[NX] = mv->ad[j];
        double (*Sn)[NX] = mv->sr[j + 1];
        stage_input(bd, j, B);
        for (a = 0; a < NX; a++) { /* S B */
            for (i = 0; i < NU; i++) {
                acc = 0.0;
                for (b = 0; b < NX; b++) {
                    acc += Sn[a][b] * B[b][i];
                }
                SB[a][i] = acc;
            }
        }
        for (i = 0; i < NU; i++) { /* M = R + B'S B */
            for (k = 0; k < NU; k++) {
                acc = RW[i][k];
                for (a = 0; a < NX; a++) {
                    acc += B[a][i] * SB[a][k];
                }
                M[i][k] = acc;
            }
        }
        for (i = 0; i < NU; i++) {
            for (k = i + 1; k < NU; k++) {
                mean = 0.5 * (M[i][k] + M[k][i]);
                M[i][k] = mean;
                M[k][i] = mean;
            }
        }
        ginv_sym(M, Mi);
        for (a = 0; a < NX; a++) { /* B M- */
            for (i = 0; i < NU; i++) {
                acc = 0.0;
                for (k = 0; k < NU; k++) {
                    acc += B[a][k] * Mi[k][i];
                }
                BMi[a][i] = acc;
            }
        }
        for (a = 0; a < NX; a++) { /* L = B M- B' */
            for (b = a; b < NX; b++) {
                acc = 0.0;
                for (i = 0; i < NU; i++) {
                    acc += BMi[a][i] * B[b][i];
                }
                mv->lr[j][a][b] = acc;
                mv->lr[j][b][a] = acc;
            }
        }
        for (a = 0; a < NX; a++) { /* S L, K = I - S L */
            for (b = 0; b < NX; b++) {
                acc = 0.0;
                for (k = 0; k < NX; k++) {
                    acc += Sn[a][k] * mv->lr[j][k][b];
                }
                SL[a][b] = acc;
                mv->kr[j][a][b] = (a == b ? 1.0 : 0.0) - acc;
            }
        }
        for (a = 0; a < NX; a++) { /* T = S - S L S */
            for (b = a; b < NX; b++) {
                acc = Sn[a][b];
                for (k = 0; k < NX; k++) {
                    acc -= SL[a][k] * Sn[k][b];
                }
                mv->tr[j][a][b] = acc;
                mv->tr[j][b][a] = acc;
            }
        }
        for (a = 0; a < NX; a++) { /* S_j = C'QC + A'T A */
            for (b = 0; b < NX; b++) {
                acc = 0.0;
                for (k = 0; k < NX; k++) {
                    acc += mv->tr[j][a][k] * A[k][b];
                }
                TA[a][b] = acc;
            }
        }
        for (a = 0; a < NX; a++) {
            for (b = a; b < NX; b++) {
                acc = 0.5 * (qx[a][b] + qx[b][a]);
                for (k = 0; k < NX; k++) {
                    acc += A[k][a] * TA[k][b];
                }
                mv->sr[j][a][b] = acc;
                mv->sr[j][b][a] = acc;
            }
        }
    }
    for (j = 0; j < NH; j++) { /* each label's move and d'S_{j+1}d */
        stage_input(bd, j, B);
        for (k = 0; k < NL; k++) {
            const signed char *pat = PAT[FULL.pat[k]];
            for (a = 0; a < NX; a++) {
                acc = 0.0;
                for (i = 0; i < NU; i++) {
                    acc += B[a][i] * pat[i];
                }
                mv->dir[j][k][a] = acc;
            }
            quad = 0.0;
            for (a = 0; a < NX; a++) {
                row = 0.0;
                for (b = 0; b < NX; b++) {
                    row += mv->sr[j + 1][a][b] * mv->dir[j][k][b];
                }
                quad += mv->dir[j][k][a] * row;
            }
            mv->dsd[j][k] = quad;
        }
    }
}
//@endif

/* One solve from a filled w->ref and w->prev. */
static int solve(mpcq_work *w, const double *x_qs, const unsigned char *available, signed char *u,
                 double *cost)
{
    mpcq_table tabs[NH];
    int a, i, j, done;
    for (j = 0; j < NH; j++) {
        const unsigned char *row = available ? available + j * NU : 0;
        if (!row || all_available(row)) {
            w->tab[j] = &FULL;
        } else if (j > 0 && w->tab[j - 1] != &FULL && memcmp(row, row - NU, NU) == 0) {
            w->tab[j] = w->tab[j - 1];
        } else {
            build_table(row, &tabs[j]);
            w->tab[j] = &tabs[j];
        }
    }
    prepare(w);
    for (a = 0; a < NX; a++) {
        w->xs[0][a] = x_qs[a];
    }
    w->acc[0] = 0.0;
    w->depth = 0;
    w->nodes = 0;
    w->pass = 0;
    w->found = 0;
    w->limit = INFINITY;
    w->best_cost = INFINITY;
    w->min_cut = INFINITY;
    expand(w, 0);
    done = search(w);
    if (!w->found) {
        memset(u, 0, NH * NU);
        *cost = INFINITY;
        return MPCQ_INFEASIBLE;
    }
    for (j = 0; j < NH; j++) {
        const signed char *pat = PAT[w->tab[j]->pat[w->best[j]]];
        for (i = 0; i < NU; i++) {
            u[j * NU + i] = pat[i];
        }
    }
    *cost = w->best_cost;
    return done ? MPCQ_OPTIMAL : MPCQ_BUDGET;
}

/* w->prev and w->ref of a general solve; MPCQ_BAD_INPUT for a u_prev off its levels, else 0. */
static int start_general(mpcq_work *w, const double *reference, const signed char *u_prev)
{
    int i, j, code = 0;
    for (i = 0; i < NU; i++) {
        int v = u_prev ? u_prev[i] - LEVEL_LOW : -LEVEL_LOW;
        if (v < 0 || v >= LEVEL_SPAN || LVL[i][v] < 0) {
            return MPCQ_BAD_INPUT;
        }
        code += LVL[i][v] * RADIX[i];
    }
    w->prev = code;
    for (j = 0; j <= NH; j++) {
        for (i = 0; i < NY; i++) {
            w->ref[j][i] = reference[j * NY + i];
        }
    }
    return 0;
}

int mpcq_solve_general(const double *x_qs, const double *reference, const signed char *u_prev,
                       const unsigned char *available, signed char *u, double *cost)
{
    mpcq_work w;
    if (start_general(&w, reference, u_prev)) {
        return MPCQ_BAD_INPUT;
    }
#if MPCQ_MOVING
    fill_model(&w.model, 0, 0, 0);
#endif
    return solve(&w, x_qs, available, u, cost);
}
//@if MOVING

int mpcq_solve_moving(const double *x_qs, const double *reference, const signed char *u_prev,
                      const unsigned char *available, const double *ad, const double *bd,
                      const double *wv, signed char *u, double *cost)
{
    mpcq_work w;
    if (start_general(&w, reference, u_prev)) {
        return MPCQ_BAD_INPUT;
    }
    fill_model(&w.model, ad, bd, wv);
    return solve(&w, x_qs, available, u, cost);
}
//@endif
//@if XREF


int mpcq_solve(const double *x_qs, const double *x_ref, const unsigned char *available,
               signed char *u, double *cost)
{
    mpcq_work w;
    double rho[NX], acc;
    int i, j, b, code = 0;
    for (i = 0; i < NU; i++) {
        code += LVL[i][-LEVEL_LOW] * RADIX[i]; /* u_prev = 0 */
    }
    w.prev = code;
    for (j = 0; j <= NH; j++) {
        for (i = 0; i < NX; i++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += PHIP[j][i][b] * x_ref[b];
            }
            rho[i] = acc;
        }
        for (i = 0; i < NY; i++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += rho[b] * CM[i][b];
            }
            w.ref[j][i] = acc;
        }
    }
#if MPCQ_MOVING
    fill_model(&w.model, 0, 0, 0);
#endif
    return solve(&w, x_qs, available, u, cost);
}
//@endif
//@if OBSERVER

void mpcq_correct(double *x_hat, const double *y)
{
    double innovation[NM], acc;
    int a, b, i;
    for (i = 0; i < NM; i++) {
        acc = y[i];
        for (b = 0; b < NX; b++) {
            acc -= OBS_CM[i][b] * x_hat[b];
        }
        innovation[i] = acc;
    }
    for (a = 0; a < NA; a++) {
        acc = 0.0;
        for (i = 0; i < NM; i++) {
            acc += OBS_GAIN[a][i] * innovation[i];
        }
        x_hat[a] += acc;
    }
}

void mpcq_predict(double *x_hat, const signed char *u)
{
    double next[NX], acc;
    int a, b, i;
    for (a = 0; a < NX; a++) {
        acc = WA[a];
        for (b = 0; b < NX; b++) {
            acc += AD[a][b] * x_hat[b];
        }
        for (i = 0; i < NU; i++) {
            acc += OBS_B[a][i] * u[i];
        }
#if MPCQ_OBS_DISTURBANCES > 0
        for (i = 0; i < ND; i++) {
            acc += OBS_G[a][i] * x_hat[NX + i];
        }
#endif
        next[a] = acc;
    }
    for (a = 0; a < NX; a++) {
        x_hat[a] = next[a];
    }
}
//@endif
