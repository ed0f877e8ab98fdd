# Stacks the render rows of the real-KITTI frames into docs/pictures/kitti-real.png (docs/kitti-real.md).
# usage (in the folder holding data/ and the row_*.png renders): python compose.py WIDTH OUT.png
from PIL import Image
import numpy as np, sys
W=int(sys.argv[1]); OUT=sys.argv[2]
BG=(16,16,20)
imgs={"08":"data/sequences/08/image_2/000295.png","obj000008":"data/sequences/obj000008/image_2/000008.png","obj000000":"data/sequences/obj000000/image_2/000000.png"}
rows=[]; cams=[]
for q in ["08","obj000008","obj000000"]:
    r=Image.open(f"row_{q}.png").convert("RGB")
    r=r.crop((0,0,r.width,318))
    c=Image.new("RGB",(2021,318),BG); c.paste(r,(0,0)); rows.append(c)
    iw,ih=Image.open(imgs[q]).size
    cams.append((0,30,round(iw*240/ih)+8,270))
gap=4
H=sum(c.height for c in rows)+gap*(len(rows)-1)
full=Image.new("RGB",(2021,H),(56,56,66)); y=0; cam=np.zeros((H,2021),bool)
for c,(x0,y0,x1,y1) in zip(rows,cams):
    full.paste(c,(0,y)); cam[y+y0:y+y1,x0:x1]=True; y+=c.height+gap
s=W/2021
final=full.resize((W,round(H*s)),Image.LANCZOS)
cam=np.asarray(Image.fromarray(cam).resize(final.size,Image.NEAREST))
final.save(OUT.replace(".png","-rgb.png"))
A=np.asarray(final)
cls=[(0,0,0),(100,150,245),(100,230,245),(30,60,150),(80,30,180),(0,0,255),(255,30,30),(255,40,200),(150,30,90),(255,0,255),(255,150,255),(75,0,75),(175,0,75),(255,200,0),(255,120,50),(0,175,0),(135,60,0),(150,240,80),(255,240,150),(255,0,0)]
fixed=cls+[BG,(56,56,66),(255,255,255),(200,200,200),(128,128,128)]
NC=80
campal=np.array(Image.fromarray(A[cam].reshape(-1,1,3)).quantize(colors=NC,method=Image.Quantize.MEDIANCUT).getpalette()[:NC*3]).reshape(-1,3)
nr=256-len(fixed)-NC
restpal=np.array(Image.fromarray(A[~cam].reshape(-1,1,3)).quantize(colors=nr,method=Image.Quantize.MEDIANCUT).getpalette()[:nr*3]).reshape(-1,3)
pal=np.vstack([np.array(fixed),campal,restpal]).astype(np.uint8)
p=Image.new("P",(1,1)); p.putpalette(pal.reshape(-1).tolist())
qn=np.asarray(final.quantize(palette=p,dither=Image.Dither.NONE)); qd=np.asarray(final.quantize(palette=p,dither=Image.Dither.FLOYDSTEINBERG))
res=Image.fromarray(qn.astype(np.uint8),"P"); res.putpalette(pal.reshape(-1).tolist()); res.save(OUT,optimize=True)
err=np.abs(np.asarray(res.convert("RGB")).astype(int)-A.astype(int)).sum(2)
print(final.size, "err non-cam %.1f cam %.1f"%(err[~cam].mean(), err[cam].mean()))
