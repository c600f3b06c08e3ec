"""HL7 FHIR R4 export: a Bundle with one Observation "Wound size panel" (LOINC 72287-6) per measurement.

Components (``../shared/docs/clinical.md``), from the *clinical* numbers,
never the bounding-box extents: length 39126-8 ← ``length_mm``, width
39125-0 ← ``width_mm``, depth 39127-6 ← ``max_depth_mm`` (all ``cm``), area
89260-4 ← ``area_mm2`` (``cm2``); UCUM units.  Perimeter, volume, mean depth
and the minimum-volume box extents have no LOINC code and are carried under
the project's code system :data:`PROJECT_SYSTEM`.

Quality: ``ok`` → status ``final``; ``low_confidence`` → ``preliminary`` with
the reasons as a note; ``rejected`` → not exported as a measurement (an error
when nothing else is left).  The Observation's status is the worst number's;
each component whose own status is not ``ok`` (``quality.by_measure``) carries
an ``interpretation`` coded in :data:`MEASURE_QUALITY_SYSTEM` whose text gives
that number's reasons (a component has no ``note`` in R4), so a superficial
wound's area stays unmarked while its depth reads "low confidence".  Each component's 1σ uncertainty is an extension
(:data:`UNCERTAINTY_URL`) and, with the smallest detectable change, a note.
The bundle also holds the Patient (by pseudonym), the Device (the camera) and
a DocumentReference for the capture (its SHA-256) that ``derivedFrom`` points
to.  The JSON is plain dicts: no FHIR library is needed at run time (the
tests validate it with ``fhir.resources.R4B``).
"""

from __future__ import annotations

import json
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .. import __version__
from ..io import atomic_write_bytes
from .source import ExportError, ExportRecord, ExportSource, deidentify

LOINC = "http://loinc.org"
UCUM = "http://unitsofmeasure.org"
SNOMED = "http://snomed.info/sct"
PROJECT_SYSTEM = "urn:woundview:fhir:CodeSystem:wound-measures"
UNCERTAINTY_URL = "urn:woundview:fhir:StructureDefinition:uncertainty-1sigma"
SDC_URL = "urn:woundview:fhir:StructureDefinition:smallest-detectable-change"
IDENT_SYSTEM = "urn:woundview:fhir:identifier"
MEASURE_QUALITY_SYSTEM = "urn:woundview:fhir:CodeSystem:measure-quality"
#: a number's status → (code, display) of its component's interpretation (``ok`` gets none)
MEASURE_QUALITY_CODES = {"low_confidence": ("low-confidence", "Low confidence"), "rejected": ("rejected", "Rejected")}
PANEL = ("72287-6", "Wound size panel")

#: (measurement key, system, code, display, unit, factor from the key's unit)
COMPONENTS = (
    ("length_mm", LOINC, "39126-8", "Length of Wound", "cm", 0.1),
    ("width_mm", LOINC, "39125-0", "Width of Wound", "cm", 0.1),
    ("max_depth_mm", LOINC, "39127-6", "Depth of Wound", "cm", 0.1),
    ("area_mm2", LOINC, "89260-4", "Area of wound", "cm2", 0.01),
    ("perimeter_mm", PROJECT_SYSTEM, "perimeter", "Perimeter of wound", "cm", 0.1),
    ("volume_mm3", PROJECT_SYSTEM, "volume", "Volume of wound", "cm3", 0.001),
    ("mean_depth_mm", PROJECT_SYSTEM, "mean-depth", "Mean depth of wound", "cm", 0.1),
    ("box_length_mm", PROJECT_SYSTEM, "box-length", "Minimum-volume bounding box, largest extent", "cm", 0.1),
    ("box_width_mm", PROJECT_SYSTEM, "box-width", "Minimum-volume bounding box, middle extent", "cm", 0.1),
    ("box_depth_mm", PROJECT_SYSTEM, "box-depth", "Minimum-volume bounding box, smallest extent", "cm", 0.1),
)


def _qty(value: float, unit: str) -> dict:
    return {"value": round(float(value), 6), "unit": unit, "system": UCUM, "code": unit}


def _urn() -> str:
    return f"urn:uuid:{uuid.uuid4()}"


def _fhir_time(rec: ExportRecord) -> str | None:
    if rec.deidentified:
        y = rec.visit.get("year")
        return None if y is None else f"{int(y):04d}"
    t = rec.visit.get("visited_at")
    if t is None:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return t.isoformat(timespec="seconds")


def observation(
    rec: ExportRecord, *, patient_ref: str | None, device_ref: str | None, capture_ref: str | None
) -> dict[str, Any]:
    status = rec.quality_status
    if status == "rejected":
        raise ExportError(
            "a rejected measurement is not exported as a measurement"
            + (f" ({'; '.join(rec.quality_reasons)})" if rec.quality_reasons else "")
        )
    obs: dict[str, Any] = {
        "resourceType": "Observation",
        "status": "final" if status == "ok" else "preliminary",
        "category": [
            {
                "coding": [
                    {
                        "system": "http://terminology.hl7.org/CodeSystem/observation-category",
                        "code": "exam",
                        "display": "Exam",
                    }
                ]
            }
        ],
        "code": {"coding": [{"system": LOINC, "code": PANEL[0], "display": PANEL[1]}], "text": PANEL[1]},
    }
    mid = rec.provenance.get("measurement_id")
    if mid is not None:
        obs["identifier"] = [
            {"system": f"{IDENT_SYSTEM}:measurement", "value": f"{mid}/v{rec.provenance.get('version', 1)}"}
        ]
    if patient_ref:
        obs["subject"] = {"reference": patient_ref}
    t = _fhir_time(rec)
    if t:
        obs["effectiveDateTime"] = t
    site = rec.wound.get("body_site")
    if site:
        cc: dict[str, Any] = {"text": site}
        if rec.wound.get("body_site_code"):
            cc["coding"] = [{"system": SNOMED, "code": str(rec.wound["body_site_code"])}]
        obs["bodySite"] = cc
    if device_ref:
        obs["device"] = {"reference": device_ref}
    alg, model = rec.provenance.get("algorithm_version"), rec.provenance.get("model_version")
    obs["method"] = {
        "coding": [
            {
                "system": PROJECT_SYSTEM,
                "code": "rgbd-3d-reconstruction",
                "display": "Non-contact 3D measurement from an RGB-D sweep",
            }
        ],
        "text": f"woundview {alg or 'unknown version'}" + (f", segmentation model {model}" if model else ""),
    }
    if capture_ref:
        obs["derivedFrom"] = [{"reference": capture_ref}]
    notes = []
    if status == "low_confidence":
        notes.append("Low confidence: " + ("; ".join(rec.quality_reasons) or "no reason given"))
    comps, unc_text = [], []
    quality = rec.quality
    for key, system, code, display, unit, factor in COMPONENTS:
        c: dict[str, Any] = {
            "code": {"coding": [{"system": system, "code": code, "display": display}], "text": display}
        }
        own = quality.status_of(key)
        if own != "ok":
            qcode, qdisplay = MEASURE_QUALITY_CODES[own]
            why = quality.reasons_of(key)
            c["interpretation"] = [
                {
                    "coding": [{"system": MEASURE_QUALITY_SYSTEM, "code": qcode, "display": qdisplay}],
                    "text": f"{qdisplay}: " + ("; ".join(why) or "no reason given"),
                }
            ]
        v = rec.value(key)
        if v is None:
            c["dataAbsentReason"] = {
                "coding": [{"system": "http://terminology.hl7.org/CodeSystem/data-absent-reason", "code": "unknown"}]
            }
        else:
            c["valueQuantity"] = _qty(v * factor, unit)
            s = rec.sigma(key)
            if s is not None:
                c["extension"] = [{"url": UNCERTAINTY_URL, "valueQuantity": _qty(s * factor, unit)}]
                unc_text.append(f"{display.lower()} ±{s * factor:.3g} {unit}")
            if key == "area_mm2" and rec.value("area_sdc_mm2") is not None:
                sdc = rec.value("area_sdc_mm2") * factor
                c.setdefault("extension", []).append({"url": SDC_URL, "valueQuantity": _qty(sdc, unit)})
        comps.append(c)
    obs["component"] = comps
    if unc_text:
        notes.append("Uncertainty (1 sigma): " + ", ".join(unc_text) + ".")
    if rec.value("area_sdc_mm2") is not None:
        notes.append(f"Smallest detectable change of the area: {rec.value('area_sdc_mm2') * 0.01:.3g} cm2.")
    if notes:
        obs["note"] = [{"text": n} for n in notes]
    return obs


def bundle(source: ExportSource, *, deidentify_: bool = False) -> dict[str, Any]:
    records = [deidentify(r) if deidentify_ else r for r in source.records]
    usable = [r for r in records if r.quality_status != "rejected"]
    if not usable:
        reasons = "; ".join(sorted({x for r in records for x in r.quality_reasons}))
        raise ExportError(
            "the measurement is rejected and is not exported as a measurement"
            + (f" ({reasons})" if reasons else "")
            + "; export csv or json to keep the record"
        )
    entries = []

    def add(res: dict) -> str:
        url = _urn()
        entries.append({"fullUrl": url, "resource": res})
        return url

    first = usable[0]
    patient_ref = None
    if first.patient.get("pseudonym"):
        p: dict[str, Any] = {
            "resourceType": "Patient",
            "identifier": [{"system": f"{IDENT_SYSTEM}:patient-pseudonym", "value": first.patient["pseudonym"]}],
        }
        if not deidentify_:
            if first.patient.get("name"):
                p["name"] = [{"text": first.patient["name"]}]
            if first.patient.get("external_ref"):
                p["identifier"].append(
                    {"system": f"{IDENT_SYSTEM}:external-ref", "value": first.patient["external_ref"]}
                )
        if first.patient.get("birth_date"):
            p["birthDate"] = str(first.patient["birth_date"])[:4] if deidentify_ else str(first.patient["birth_date"])
        patient_ref = add(p)
    for rec in usable:
        device_ref = None
        if rec.device:
            d: dict[str, Any] = {
                "resourceType": "Device",
                "deviceName": [
                    {
                        "name": str(rec.device.get("name") or rec.device.get("model") or "RGB-D camera"),
                        "type": "model-name",
                    }
                ],
            }
            if not deidentify_ and rec.device.get("serial"):
                d["serialNumber"] = str(rec.device["serial"])
            device_ref = add(d)
        capture_ref = None
        if rec.provenance.get("capture_sha256"):
            doc: dict[str, Any] = {
                "resourceType": "DocumentReference",
                "status": "current",
                "identifier": [{"system": f"{IDENT_SYSTEM}:capture-sha256", "value": rec.provenance["capture_sha256"]}],
                "description": "RGB-D capture and its reconstruction (SHA-256 over the stored files)",
                "content": [{"attachment": {"contentType": "application/octet-stream", "title": "woundview capture"}}],
            }
            if patient_ref:
                doc["subject"] = {"reference": patient_ref}
            capture_ref = add(doc)
        add(observation(rec, patient_ref=patient_ref, device_ref=device_ref, capture_ref=capture_ref))
    b: dict[str, Any] = {
        "resourceType": "Bundle",
        "type": "collection",
        "meta": {
            "tag": [{"system": PROJECT_SYSTEM, "code": "woundview-export", "display": f"woundview {__version__}"}]
        },
        "entry": entries,
    }
    if not deidentify_:
        b["timestamp"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return b


def write_fhir(source: ExportSource, out: Path, *, deidentify_: bool = False) -> None:
    atomic_write_bytes(out, (json.dumps(bundle(source, deidentify_=deidentify_), indent=2) + "\n").encode())
