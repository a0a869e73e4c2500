from lcsim_core.orbit import Catalog
from lcsim_core.plan import plan_night
from station_config import load_station

goes16 = Catalog.from_text("""GOES 16
1 41866U 16071A   24169.85396544 -.00000226  00000+0  00000+0 0  9995
2 41866   0.0697 254.6263 0000473 177.8557  66.3349  1.00272294 27794""")
plan = plan_night(goes16, load_station("pogs"), start="2024-06-17", step_s=60)  # the coming night
for w in plan.windows:
    print(w["name"], w["start"].iso[:16], "to", w["end"].iso[:16], f"peak {w['peak_elevation_deg']:.1f} deg")
print(plan.objects["reason"][0], "- elements", round(float(plan.objects["element_age_days"][0]), 1), "days old")
