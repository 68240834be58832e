#!/usr/bin/env python3
"""Independent reference for the GMR frames on CITR (docs/findings.md, Real walking):
scikit-learn's GaussianMixture as the trajectory GMR in the absolute frame
(positions) or the velocity frame (per-step displacements), a numpy moment-
matching rollout, per-horizon covariance scales from 4-fold cross-validation
over the learning tracks (track i held out in fold i mod 4, 90 % level), and
the coverage of the 50/90/95 % ellipses on the clip-04 tracks, raw and
calibrated. A last block fits a 2-D Student-t per horizon to the held-out
D_M^2 (explored, not in coworker).

    .venv/bin/python scripts/citr_frames.py abs|rel UNITS RIDGE [../shared/data/citr-p2p-uni]

e.g. `rel 6 4e-4` (coworker's defaults). Takes ~35 s.
"""
import sys, numpy as np
from sklearn.mixture import GaussianMixture
from scipy.stats import chi2
ROOT = sys.argv[4] if len(sys.argv) > 4 else "../shared/data/citr-p2p-uni"
DT = 0.03; D = 4; T = 66
def load(c,p):
    a=np.genfromtxt(f"{ROOT}/unidirection_no_vehicle_{c:02d}/p{p}.csv",delimiter=",",skip_header=1,usecols=(0,2,3))
    t=a[:,0]/29.97; t=t-t[0]; g=np.arange(0,t[-1],DT)
    return np.stack([np.interp(g,t,a[:,1]),np.interp(g,t,a[:,2])],1)
FRAME=sys.argv[1]; M=int(sys.argv[2]); RIDGE=float(sys.argv[3])
H=2*(D-1)
def feats(x):
    # joint rows: history newest first (H), then output (2)
    rows=[]
    if FRAME=="abs":
        for t in range(D-1,len(x)):
            rows.append(np.concatenate([x[t-i] for i in range(1,D)]+[x[t]]))
    else:
        v=np.diff(x,axis=0)  # v[t-1]=x[t]-x[t-1]
        for t in range(D,len(x)):
            rows.append(np.concatenate([x[t-i]-x[t-i-1] for i in range(1,D)]+[x[t]-x[t-1]]))
    return np.array(rows)
class Comp:
    def __init__(s,g):
        s.r=[]
        for k in range(g.n_components):
            mu,S=g.means_[k],g.covariances_[k]
            Shh=S[:H,:H]; Sch=S[H:,:H]; A=np.linalg.solve(Shh,Sch.T).T
            C=S[H:,H:]-A@Sch.T
            s.r.append((np.log(g.weights_[k]),mu[:H],Shh,np.linalg.inv(Shh),np.linalg.slogdet(Shh)[1],A,mu[H:]-A@mu[:H],C))
    def step(s,h):
        lw=np.array([lp-0.5*(h-m)@Si@(h-m)-0.5*ld for lp,m,S,Si,ld,A,b,C in s.r]); w=np.exp(lw-lw.max()); w/=w.sum()
        return w
def rollout(cm,recent):
    # recent: most recent first positions, need D-1 (abs) or D (rel)
    out_m=[];out_c=[]
    if FRAME=="abs":
        n=H; s=np.concatenate(recent[:D-1]); P=np.zeros((n,n))
        for _ in range(T):
            w=cm.step(s); ys=[A@s+b for (_,_,_,_,_,A,b,C) in cm.r]; y=sum(wi*yi for wi,yi in zip(w,ys))
            cov=np.zeros((2,2)); cross=np.zeros((2,n))
            for wi,yi,(_,_,_,_,_,A,b,C) in zip(w,ys,cm.r):
                dm=yi-y; cov+=wi*(C+np.outer(dm,dm)+A@P@A.T); cross+=wi*A@P
            out_m.append(y); out_c.append(cov)
            s2=np.concatenate([y,s[:-2]]); P2=np.zeros((n,n)); P2[:2,:2]=cov; P2[:2,2:]=cross[:,:-2]; P2[2:,:2]=cross[:,:-2].T; P2[2:,2:]=P[:-2,:-2]
            s,P=s2,P2
    else:
        # state: [pos x_{t-1} (2), diffs newest first (H)]
        n=H+2; s=np.concatenate([recent[0]]+[recent[i]-recent[i+1] for i in range(D-1)]); P=np.zeros((n,n))
        for _ in range(T):
            h=s[2:]; Ph=P[2:,2:]; Ps=P[:,2:]
            w=cm.step(h); ys=[A@h+b for (_,_,_,_,_,A,b,C) in cm.r]; y=sum(wi*yi for wi,yi in zip(w,ys))
            cov=np.zeros((2,2)); cross=np.zeros((2,n))
            for wi,yi,(_,_,_,_,_,A,b,C) in zip(w,ys,cm.r):
                dm=yi-y; cov+=wi*(C+np.outer(dm,dm)+A@Ph@A.T); cross+=wi*A@Ps.T
            # new pos = pos + y
            E=np.zeros((n,n)); # linear part: s' = [pos+y, y, h[:-2]]
            # build full covariance of [s, y]
            F=np.zeros((n+2,n+2)); F[:n,:n]=P; F[n:,n:]=cov; F[n:,:n]=cross; F[:n,n:]=cross.T
            L=np.zeros((n,n+2)); L[0:2,0:2]=np.eye(2); L[0:2,n:]=np.eye(2); L[2:4,n:]=np.eye(2)
            for i in range(H-2): L[4+i,2+i]=1
            mean_full=np.concatenate([s,y]); s=L@mean_full; P=L@F@L.T
            out_m.append(s[:2]); out_c.append(P[:2,:2].copy())
    return np.array(out_m),np.array(out_c)
NEED=D-1 if FRAME=="abs" else D
def d2s(cm,tracks,stride=5):
    res=[]
    for x in tracks:
        for t in range(NEED,len(x)-T,stride):
            recent=[x[t-i] for i in range(NEED)]
            m,c=rollout(cm,recent); tr=x[t+1:t+1+T]; e=tr-m
            d2=np.array([ei@np.linalg.solve(ci,ei) for ei,ci in zip(e,c)])
            res.append((np.linalg.norm(e,axis=1),d2))
    return res
def fit(tracks):
    z=np.concatenate([feats(x) for x in tracks])
    g=GaussianMixture(M,covariance_type="full",reg_covar=RIDGE,random_state=0,max_iter=500).fit(z)
    return Comp(g)
learn=[load(c,p) for c in (1,2,3) for p in range(1,9)]; tests=[load(4,p) for p in range(1,9)]
# CV scales
allcv=[]
for f in range(4):
    tr=[x for i,x in enumerate(learn) if i%4!=f]; ho=[x for i,x in enumerate(learn) if i%4==f]
    allcv+=d2s(fit(tr),ho)
D2=np.array([d for _,d in allcv]); sc=np.quantile(D2,0.9,axis=0)/chi2.ppf(0.9,2); sc=np.maximum.accumulate(sc)
cm=fit(learn); r=d2s(cm,tests); E=np.array([e for e,_ in r]); Dt=np.array([d for _,d in r])
print(f"{FRAME} M={M} ridge={RIDGE}: ADE1 {E[:,:33].mean():.3f} ADE2 {E.mean():.3f} | scale@1s {sc[32]:.1f} @2s {sc[65]:.1f} | cvq50/chi {np.median(D2[:,32])/chi2.ppf(.5,2):.2f}")
for name,s in (("raw",np.ones(T)),("cal",sc)):
    out=[]
    for h in (32,65):
        for a in (.5,.9,.95): out.append(f"{(Dt[:,h]/s[h]<chi2.ppf(a,2)).mean():.2f}")
    print(f"  {name}: cov50/90/95@1s {' '.join(out[:3])}  @2s {' '.join(out[3:])}")
def g(a,nu): return -2*np.log(1-a) if not np.isfinite(nu) else nu*((1-a)**(-2/nu)-1)
def fitnu(q50,q90):
    r=q90/q50
    if r<=g(.9,np.inf)/g(.5,np.inf): return np.inf
    lo,hi=0.5,1e6
    for _ in range(200):
        mid=np.sqrt(lo*hi)
        if g(.9,mid)/g(.5,mid)>r: lo=mid
        else: hi=mid
    return mid
out=[]
for h in (32,65):
    q50,q90=np.quantile(D2[:,h],.5),np.quantile(D2[:,h],.9); nu=fitnu(q50,q90); s=q90/g(.9,nu)
    out.append(f"h={h+1} nu={nu:.2f} s={s:.2f}: "+" ".join(f"{(Dt[:,h]<s*g(a,nu)).mean():.2f}" for a in (.5,.9,.95)))
print("  t-cal:", " | ".join(out))
def fit2(d):
    best=None
    for nu in list(np.exp(np.linspace(np.log(0.8),np.log(200),120)))+[np.inf]:
        for s in np.exp(np.linspace(np.log(0.05),np.log(1000),400)):
            err=max(abs((d<s*g(a,nu)).mean()-a) for a in (.5,.9,.95))
            if best is None or err<best[0]: best=(err,nu,s)
    return best
out=[]
for h in (32,65):
    err,nu,s=fit2(D2[:,h])
    out.append(f"h={h+1} nu={nu:.2f} s={s:.2f} cverr={err:.3f}: "+" ".join(f"{(Dt[:,h]<s*g(a,nu)).mean():.2f}" for a in (.5,.9,.95)))
print("  t-fit3:", " | ".join(out))
