# Class shares of the predicted grids inside the camera field of view (docs/kitti-real.md, "What the
# model predicts"). usage: python stats.py (in the folder holding data/ and out/)
import numpy as np, sys, glob, os
NAMES="empty car bicycle motorcycle truck other-vehicle person bicyclist motorcyclist road parking sidewalk other-ground building fence vegetation trunk terrain pole traffic-sign".split()
inv=[0,10,11,15,18,20,30,31,32,40,44,48,49,50,51,70,71,72,80,81]
lut=np.zeros(400,np.int64)
for i,o in enumerate(inv): lut[o]=i
lm={0:0,1:0,10:1,11:2,13:5,15:3,16:5,18:4,20:5,30:6,31:7,32:8,40:9,44:10,48:11,49:12,50:13,51:14,52:0,60:9,70:15,71:16,72:17,80:18,81:19,99:0,252:1,253:7,254:6,255:8,256:5,257:5,258:4,259:5}
gtl=np.full(400,255,np.int64)
for k,v in lm.items(): gtl[k]=v if (v!=0 or k==0) else 255
def load(p, gt=False):
    a=np.fromfile(p,dtype='<u2')
    return (gtl if gt else lut)[a].reshape(256,256,32)
def fov_mask(calib, W, H):
    d={}
    for l in open(calib):
        k,v=l.split(':',1); d[k]=np.array([float(x) for x in v.split()]).reshape(3,4)
    P=d['P2']; T=np.vstack([d['Tr'],[0,0,0,1]])
    i,j,k=np.meshgrid(np.arange(256),np.arange(256),np.arange(32),indexing='ij')
    c=np.stack([0.2*i+0.1,-25.6+0.2*j+0.1,-2+0.2*k+0.1,np.ones_like(i,dtype=float)],-1).reshape(-1,4)
    q=(P@T@c.T).T
    u=q[:,0]/q[:,2]; v=q[:,1]/q[:,2]
    m=(q[:,2]>0)&(u>=0)&(u<W)&(v>=0)&(v<H)
    return m.reshape(256,256,32)
def describe(name, g, fov, valid=None):
    sel = fov if valid is None else (fov & valid)
    occ=(g>0)&sel
    n=sel.sum()
    cnt=np.bincount(g[occ].ravel(),minlength=20)
    top=[(NAMES[c], 100*cnt[c]/max(occ.sum(),1)) for c in np.argsort(-cnt) if cnt[c]>0][:6]
    ks=np.nonzero(occ)[2]
    print(f"  {name:9s} occupied {100*occ.sum()/n:5.1f}% of in-FOV voxels; mean height {(-2+0.2*ks.mean()+0.1) if len(ks) else float('nan'):.2f} m; max z {(-2+0.2*ks.max()+0.1) if len(ks) else float('nan'):.1f} m; top classes: "+", ".join(f"{a} {b:.1f}%" for a,b in top))
    surface(g, fov)
    return cnt
def surface(g, fov):
    """The columns in view: class shares of their top occupied voxel, the ego lane's top class
    (|y| < 2 m, x 4-30 m) and the share of columns with >= 1 m (5 voxels) occupied in view."""
    occ=(g>0)&fov
    cols=fov.any(2)
    has=occ.any(2)&cols
    top_k=31-np.argmax(occ[:,:,::-1],axis=2)
    top=np.take_along_axis(g,top_k[:,:,None],2)[:,:,0]
    def shares(mask):
        c=np.bincount(top[mask].ravel(),minlength=20); t=max(c.sum(),1)
        return ", ".join(f"{NAMES[k]} {100*c[k]/t:.0f}%" for k in np.argsort(-c)[:3] if c[k]>0)
    i=np.arange(256)[:,None]; j=np.arange(256)[None,:]
    x=0.2*i+0.1; y=-25.6+0.2*j+0.1
    lane=has&(np.abs(y)<2)&(x>=4)&(x<=30)
    tall=(occ.sum(2)>=5)&cols
    print(f"            top surface: {shares(has)}; ego lane: {shares(lane)}; columns >= 1 m tall {100*tall.sum()/max(cols.sum(),1):.1f}%")
if __name__=="__main__":
    from PIL import Image
    root, out = sys.argv[1], sys.argv[2]
    for seqd in sorted(glob.glob(root+"/sequences/*")):
        seq=os.path.basename(seqd)
        for img in sorted(glob.glob(seqd+"/image_2/*.png")):
            f=os.path.basename(img)[:-4]
            W,H=Image.open(img).size
            fov=fov_mask(seqd+"/calib.txt",W,H)
            print(f"{seq}/{f}  ({W}x{H}), in-FOV voxels {fov.sum()}")
            for nm,p in [("coarse",f"{out}/sequences/{seq}/coarse/{f}.label"),("refined",f"{out}/sequences/{seq}/predictions/{f}.label")]:
                if os.path.exists(p): describe(nm, load(p), fov)
            gp=f"{seqd}/voxels/{f}.label"
            if os.path.exists(gp):
                gt=load(gp,True); valid=gt!=255
                describe("gt", np.where(valid,gt,0), fov, valid)
