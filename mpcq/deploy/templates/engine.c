//@ engine.c: the search of the generated mpcq_solver.c (mpcq codegen), copied after the text of
//@ mpcq_solver.c.in. Nothing is filled in: these //@ notes are dropped, and the lines between
//@ //@if XREF and //@endif (mpcq_solve, the paper's call) are kept only for scenarios with a
//@ system to emulate (MPCQ_HAS_XREF 1), and those between //@if MOVING and //@endif (the model of
//@ each solve, mpcq_solve_moving) only for `mpcq codegen --time-varying`. The model is read through
//@ AD_(j), BD_(j), WA_(j), DIR_(j), SR_, TR_, SGMI_, MI_ and DSD_: the baked tables, or with MPCQ_MOVING the
//@ solve's own, stage by stage. //@if OBSERVER keeps mpcq_correct and mpcq_predict (--observer).
//@ It uses the macros and tables of mpcq_solver.c.in, so it
//@ is compiled as part of the generated mpcq_solver.c (tests/test_codegen.py, with STRICT_FLAGS);
//@ as it stands it is valid C after that top, e.g. with TOP the text of a generated
//@ mpcq_solver.c (paper scenario) before "/* The search state" and DIR its folder:
//@   cc -std=c99 -pedantic -fsyntax-only -I DIR -include TOP engine.c
#if MPCQ_MOVING
/* The model of one solve, stage by stage (fill_model): A_j, w_j, B_j, the LQ cost-to-go S_j, T_j
 * and the factors S G M- and M- of K_j and L_j of the bound over its stages, each label's move and
 * d'S_{j+1}d. */
typedef struct {
    double ad[NH][NX][NX];
    double wa[NH][NX];
    double bd[NH][NX][NU];
    double sr[NH + 1][NZ][NZ];
    double tr[NH][NZ][NZ];
    double sgmi[NH][NZ][NU];
    double mi[NH][NU][NU];
    double dir[NH][NL][NZ];
    double dsd[NH][NL];
} mpcq_model;
#define AD_(j) (w->model.ad[j])
#define BD_(j) (w->model.bd[j])
#define WA_(j) (w->model.wa[j])
#define DIR_(j) (w->model.dir[j])
#define SR_ (w->model.sr)
#define TR_ (w->model.tr)
#define SGMI_ (w->model.sgmi)
#define MI_ (w->model.mi)
#define DSD_ (w->model.dsd)
#else
#define AD_(j) AD
#define BD_(j) BD
#define WA_(j) WA
#define DIR_(j) DIR
#define SR_ SR
#define TR_ TR
#define SGMI_ SGMI
#define MI_ MI
#define DSD_ DSD
#endif

/* The search state: one node per depth (depth-first, iterative). */
typedef struct {
#if MPCQ_MOVING
    mpcq_model model;
#endif
    const mpcq_table *tab[NH];
    double ref[NH + 1][NY];
    double sv[NH + 1][NZ]; /* V_j(z) = z'S_j z + 2 sv_j'z + sc_j, the admissible tail bound */
    double sc[NH + 1];
    double xs[NH + 1][NZ]; /* the bound's state z: x, then u_prev where switching terms apply */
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

/* The affine part (sv, sc) of the tail bound for this solve's reference and w (the affine term of
 * the bound's state is (w, 0)). */
static void prepare(mpcq_work *w)
{
    double pr[NY], t[NZ], inner[NZ], qr[NY], gs[NU];
    double acc, quad, row, cprime, gtg, gt, rqr, cn;
    int a, b, i, j;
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
    for (a = NX; a < NZ; a++) {
        w->sv[NH][a] = 0.0;
    }
    cn = 0.0;
    for (a = 0; a < NY; a++) {
        cn += w->ref[NH][a] * pr[a];
    }
    w->sc[NH] = cn;
    for (j = NH - 1; j >= 0; j--) {
        /* t = K s = s - (S G M-)(G's) and s'L s = (G's)'M-(G's), K = I - S G M- G', L = G M- G' */
        for (i = 0; i < NU; i++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += BD_(j)[b][i] * w->sv[j + 1][b];
            }
#if SWITCHING
            acc += w->sv[j + 1][NX + i];
#endif
            gs[i] = acc;
        }
        for (a = 0; a < NZ; a++) {
            acc = w->sv[j + 1][a];
            for (i = 0; i < NU; i++) {
                acc -= SGMI_[j][a][i] * gs[i];
            }
            t[a] = acc;
        }
        quad = 0.0;
        for (i = 0; i < NU; i++) {
            row = 0.0;
            for (b = 0; b < NU; b++) {
                row += MI_[j][i][b] * gs[b];
            }
            quad += gs[i] * row;
        }
        cprime = w->sc[j + 1] - quad;
        gtg = 0.0;
        gt = 0.0;
        for (a = 0; a < NZ; a++) {
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += TR_[j][a][b] * WA_(j)[b];
            }
            inner[a] = acc + t[a];
            if (a < NX) {
                gtg += WA_(j)[a] * acc;
                gt += WA_(j)[a] * t[a];
            }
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
        for (a = 0; a < NX; a++) { /* s_j = F_j'inner - C'Q r_j, F_j = A_j or [[A_j, B_j], [0, I]] */
            acc = 0.0;
            for (b = 0; b < NX; b++) {
                acc += AD_(j)[b][a] * inner[b];
            }
            for (b = 0; b < NY; b++) {
                acc -= CM[b][a] * qr[b];
            }
            w->sv[j][a] = acc;
        }
        for (a = 0; a < NZ - NX; a++) {
            acc = inner[NX + a];
            for (b = 0; b < NX; b++) {
                acc += BD_(j)[b][a] * inner[b];
            }
            w->sv[j][NX + a] = acc;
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
    double e[NY], y[NX], sy[NZ];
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
    /* V_{d+1}(y + d_k) = V(y) + 2 d_k'(S y + s) + d_k'S d_k, y = (A x + w, 0): the u_prev part of
     * the bound's state is the move's own pattern */
    vy = w->sc[d + 1];
    for (a = 0; a < NZ; a++) {
        row = 0.0;
        for (b = 0; b < NX; b++) {
            row += SR_[d + 1][a][b] * y[b];
        }
        sy[a] = row + w->sv[d + 1][a];
        if (a < NX) {
            vy += y[a] * (row + 2.0 * w->sv[d + 1][a]);
        }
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
        for (a = 0; a < NZ; a++) {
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
        for (a = NX; a < NZ; a++) { /* u_prev of the child: the move's pattern */
            w->xs[d + 1][a] = DIR_(d)[w->tab[d]->lab[k]][a];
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

/* G'v for v with NZ entries, G the input matrix of the bound's recursion: B, or on the state
 * z = (x, u_prev) of a problem with switching terms, over the increment v = u - u_prev, G = [[B], [I]]
 * with the dynamics F = [[A, B], [0, I]] (mpcq.solvers.kernels.general.augment); fill_model applies
 * F and G through A and B. */
static double g_dot(double B[NX][NU], int i, const double *v)
{
    double acc = 0.0;
    int a;
    for (a = 0; a < NX; a++) {
        acc += B[a][i] * v[a];
    }
#if SWITCHING
    acc += v[NX + i];
#endif
    return acc;
}

/* The model of one solve (ad N*n*n, bd N*n*m, wv N*n, each row-major per stage, or NULL for the
 * scenario's): its stages, the LQ cost-to-go of the bound over them (the compiled
 * mpcq.solvers.kernels.general.bound_model: S_N = WZ_1, M = RW + G'S G, L = G M- G', K = I - S L,
 * T = S - S L S, S_j = WZ_0 + F'T F, then the input cost R that each next state carries taken back
 * out of S_1..S_N, since the search adds each label's own), each label's move G_j u and d'S_{j+1}d.
 * The products with F and G go through A and B (S L S = (S G M-)(S G)'), which costs a fraction of
 * the dense products on the augmented state; K and L are kept as their factors S G M- and M-. */
static void fill_model(mpcq_model *mv, const double *ad, const double *bd, const double *wv)
{
    double SG[NZ][NU], M[NU][NU], Mi[NU][NU], TF[NZ][NZ];
    double H[NH][NU][NU]; /* G_j'S_{j+1}G_j: d'S_{j+1}d = u'(G_j'S_{j+1}G_j)u for d = G_j u */
    double col[NZ], acc, mean, quad;
    int j, a, b, i, k;
    for (j = 0; j < NH; j++) {
        for (a = 0; a < NX; a++) {
            for (b = 0; b < NX; b++) {
                mv->ad[j][a][b] = ad ? ad[(j * NX + a) * NX + b] : AD[a][b];
            }
            mv->wa[j][a] = wv ? wv[j * NX + a] : WA[a];
        }
    }
    for (a = 0; a < NZ; a++) {
        for (b = 0; b < NZ; b++) {
            mv->sr[NH][a][b] = 0.5 * (WZ[1][a][b] + WZ[1][b][a]);
        }
    }
    for (j = NH - 1; j >= 0; j--) {
        double (*A)[NX] = mv->ad[j];
        double (*Sn)[NZ] = mv->sr[j + 1];
        double (*T)[NZ] = mv->tr[j];
        double (*B)[NU] = mv->bd[j];
        stage_input(bd, j, B);
        for (k = 0; k < NL; k++) { /* each label's move G u */
            for (a = 0; a < NX; a++) {
                acc = 0.0;
                for (i = 0; i < NU; i++) {
                    acc += B[a][i] * LPATD[k][i];
                }
                mv->dir[j][k][a] = acc;
            }
            for (i = 0; i < NZ - NX; i++) {
                mv->dir[j][k][NX + i] = LPATD[k][i];
            }
        }
        for (a = 0; a < NZ; a++) { /* S G */
            for (i = 0; i < NU; i++) {
                SG[a][i] = g_dot(B, i, Sn[a]);
            }
        }
        for (i = 0; i < NU; i++) { /* M = RW + G'S G */
            for (k = 0; k < NU; k++) {
                acc = RW[i][k];
                for (a = 0; a < NX; a++) {
                    acc += B[a][i] * SG[a][k];
                }
#if SWITCHING
                acc += SG[NX + i][k];
#endif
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
        for (i = 0; i < NU; i++) { /* G'S'G of the next state's S' = S - [[0, 0], [0, R]]: d'S'd */
            for (k = 0; k < NU; k++) {
                H[j][i][k] = M[i][k] - RW[i][k];
#if SWITCHING
                H[j][i][k] -= WZ[0][NX + i][NX + k];
#endif
            }
        }
        for (i = 0; i < NU; i++) { /* M- and S G M-, the factors of K and L (prepare) */
            for (k = 0; k < NU; k++) {
                mv->mi[j][i][k] = Mi[i][k];
            }
            for (a = 0; a < NZ; a++) {
                acc = 0.0;
                for (k = 0; k < NU; k++) {
                    acc += SG[a][k] * Mi[k][i];
                }
                mv->sgmi[j][a][i] = acc;
            }
        }
        for (a = 0; a < NZ; a++) { /* T = S - (S G M-)(S G)', symmetric */
            for (b = a; b < NZ; b++) {
                acc = Sn[a][b];
                for (i = 0; i < NU; i++) {
                    acc -= mv->sgmi[j][a][i] * SG[b][i];
                }
                T[a][b] = acc;
                T[b][a] = acc;
            }
        }
        for (a = 0; a < NZ; a++) { /* T F: T A on x's columns, T_x B + T_u on u_prev's */
            for (b = 0; b < NX; b++) {
                acc = 0.0;
                for (k = 0; k < NX; k++) {
                    acc += T[a][k] * A[k][b];
                }
                TF[a][b] = acc;
            }
            for (i = 0; i < NZ - NX; i++) {
                TF[a][NX + i] = g_dot(B, i, T[a]);
            }
        }
        for (b = 0; b < NZ; b++) { /* S_j = WZ_0 + F'(T F) */
            for (a = 0; a < NZ; a++) {
                col[a] = TF[a][b];
            }
            for (a = 0; a <= b; a++) {
                acc = 0.0;
                if (a < NX) {
                    for (k = 0; k < NX; k++) {
                        acc += A[k][a] * col[k];
                    }
                } else {
                    acc = g_dot(B, a - NX, col);
                }
                acc += 0.5 * (WZ[0][a][b] + WZ[0][b][a]);
                mv->sr[j][a][b] = acc;
                mv->sr[j][b][a] = acc;
            }
        }
    }
    for (j = 1; j <= NH; j++) { /* the input cost, added by the search itself */
        for (a = NX; a < NZ; a++) {
            for (b = NX; b < NZ; b++) {
                mv->sr[j][a][b] -= WZ[0][a][b];
            }
        }
    }
    for (j = 0; j < NH; j++) { /* d'S_{j+1}d of each label's move d = G u: u'(G'S_{j+1}G)u */
        for (k = 0; k < NL; k++) {
            const double *u = LPATD[k];
            quad = 0.0;
            for (i = 0; i < NU; i++) {
                acc = 0.5 * H[j][i][i] * u[i];
                for (b = i + 1; b < NU; b++) {
                    acc += H[j][i][b] * u[b];
                }
                quad += u[i] * acc;
            }
            mv->dsd[j][k] = 2.0 * quad;
        }
    }
}
//@endif

/* One solve from a filled w->ref, w->prev and u_prev's part of w->xs[0]. */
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
    for (i = 0; i < NZ - NX; i++) { /* the bound's state starts at (x_qs, u_prev) */
        w->xs[0][NX + i] = u_prev ? u_prev[i] : 0.0;
    }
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
    for (i = 0; i < NZ - NX; i++) {
        w.xs[0][NX + i] = 0.0;
    }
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
            acc += BD[a][i] * u[i];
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
