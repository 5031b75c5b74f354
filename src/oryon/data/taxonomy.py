"""Object categories, synonyms and the train / test split of imported objects.

The catalogs' own "category" is a room; an object's category comes from keywords of its name. The
split holds out whole categories, so test objects and some test categories are never seen in training.
"""
from __future__ import annotations

import hashlib
import re

from oryon.data.catalog import AssetConfig

# name keyword -> object category (first match wins); the catalog's own "category" is a room.
CATEGORY_PATTERNS: list[tuple[str, str]] = [
    (r"kettle|boiler|teapot|creamer|coffee press", "kettle"),
    (r"bottle|flacon|oil servers", "bottle"),
    (r"\bmug\b|\bcup\b(?! cake)", "cup"),
    (r"glass(?!es)", "glass"),
    (r"plate|tray", "plate"),
    (r"bowl|pottery|sugar|ashtray|hashtray", "bowl"),
    (r"vase|jar|cosmetics pot|candle", "vase"),
    (r"milk", "carton"),
    (r"butter|bread|cake|hot dog|hamburger|apples|fries|steak|chicken", "food"),
    (r"mixer|brewer|coffee maker|toaster|sandwich|cooker|grill|scale|squeezer|pan\b", "kitchen appliance"),
    (r"radio|speaker|mp3|headphones", "audio device"),
    (r"phone", "phone"),
    (r"laptop|ibook|tablet", "computer"),
    (r"camera|cctv", "camera"),
    (r"remote|joystick|playstation", "game controller"),
    (r"biplane|teddy|toy|car model|train|doll|rubik|puzzle|chess|card game", "toy"),
    (r"ball\b|bat\b", "sports equipment"),
    (r"slippers|bootie|sneakers|shoes|mocassin", "shoe"),
    (r"cap\b|helmet|glove|sock", "clothing"),
    (r"bag|backpack|briefcase", "bag"),
    (r"scissors|drill|hammer|screwdriver|tape|stapler|\block|keys|flashlight", "tool"),
    (r"ruler|marker|pencil|penbox|calendar|book|newspaper", "stationery"),
    (r"fork|knife|spoon", "cutlery"),
    (r"plant|cactus|bamboo|tree", "plant"),
    (r"lamp|lantern", "lamp"),
    (r"comb|lip stick|brush|sponge|soap|towel|potty", "toiletry"),
    (r"clock|watch|thermometer", "clock"),
]
CATEGORY_SYNONYMS: dict[str, list[str]] = {
    "cup": ["mug", "coffee cup"], "bottle": ["flask"], "glass": ["tumbler", "drinking glass"],
    "plate": ["dish"], "bowl": ["basin"], "kettle": ["teapot", "pot"], "vase": ["jar", "pot"],
    "phone": ["telephone"], "computer": ["notebook computer", "laptop computer"], "shoe": ["footwear"],
    "toy": ["plaything"], "bag": ["case"], "audio device": ["speaker", "stereo"], "camera": ["photo camera"],
    "lamp": ["light"], "cutlery": ["silverware"], "plant": ["potted plant", "houseplant"],
    "carton": ["milk carton", "box"], "clock": ["timepiece"], "sports equipment": ["ball"],
}
# Names whose shape may be rotationally symmetric about the vertical axis (checked on the geometry).
SYMMETRY_CANDIDATES = re.compile(r"bottle|flacon|can\b|cup\b|mug|bowl|plate|glass(?!es)|vase|jar|pot\b|"
                                  r"pottery|sugar|ashtray|hashtray|candle|shaker|lip stick|ball|tray|dustbin", re.I)


# Categories of the miniatures (`AssetConfig.scope = "all"`), tried after CATEGORY_PATTERNS; kept
# apart so that adding words here never moves a tabletop object, and so the test split, to another
# category. The plant words catch outdoor greenery, a held-out category.
MINIATURE_PATTERNS: list[tuple[str, str]] = [
    (r"hedge|bush|flower|palm|shrub|grass|ivy|orchid|spathiphyllum|yucca|tulip|lily|fern|bonsai|ficus|"
     r"rose\b|daisy|sunflower", "plant"),
    (r"boot", "shoe"),
    (r"chair|stool|bench|seat", "chair"),
    (r"sofa|couch|settee", "sofa"),
    (r"table|desk", "table"),
    (r"\bbed\b|bunk|crib|cradle|cot\b", "bed"),
    (r"cabinet|cupboard|wardrobe|dresser|chest|drawer|shel(f|ves)|bookcase|sideboard|buffet|commode|"
     r"closet|locker|unit\b", "cabinet"),
    (r"\bcar\b|truck|\bbus\b|bike|bicycle|motor|scooter|boat|plane|tractor|van\b|trailer", "vehicle"),
    (r"\bman\b|woman|\bmale|female|\bboy\b|girl|child|person|people|baby|lady|guy|kid|snowman", "figure"),
    (r"horse|\bcat\b|\bdog\b|bulldog|siamese|bird|duck|fish\b", "animal"),
    (r"sedan|beetle|ford|jeep|ferrari|porsche", "vehicle"),
    (r"microwave|blender|cooktop", "kitchen appliance"),
    (r"bath|shower|toilet|sink|washbasin|bidet|jacuzzi", "bathroom fixture"),
    (r"fridge|refrigerator|oven|dishwasher|washer|washing|dryer|stove|hood|freezer|hob\b", "appliance"),
    (r"piano|guitar|drum|violin|harp", "musical instrument"),
    (r"\btv\b|television|screen|monitor|computer", "screen"),
    (r"fireplace|stove|heater|radiator|boiler", "heater"),
]


def object_category(name: str, miniature: bool = False) -> str:
    """Category of an object from its name (first matching keyword), else "household object".
    miniature: also try MINIATURE_PATTERNS (for the rescaled large models)."""
    for pattern, cat in CATEGORY_PATTERNS + (MINIATURE_PATTERNS if miniature else []):
        if re.search(pattern, name, re.I):
            return cat
    return "household object"


def split_objects(objects: dict[int, dict], config: AssetConfig = AssetConfig()) -> dict[int, str]:
    """Deterministic train / test split: held-out categories are test only; of the other categories,
    about 1 in `test_every` objects (by a hash of the source model) is a test object, keeping >= 1 in train."""
    split = {}
    by_cat: dict[str, list[int]] = {}
    for oid, meta in sorted(objects.items()):
        by_cat.setdefault(meta["category"], []).append(oid)
    for cat, ids in sorted(by_cat.items()):
        if cat in config.heldout_categories:
            split.update({i: "test" for i in ids})
            continue
        ranked = sorted(ids, key=lambda i: hashlib.md5(objects[i]["source_model"].encode()).hexdigest())
        n_test = len(ids) // config.test_every
        split.update({i: ("test" if r < n_test else "train") for r, i in enumerate(ranked)})
    return split
